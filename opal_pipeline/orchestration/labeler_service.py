"""The labeler behind the reward stage: one object that answers queries for any dataset.

`LabelerService` runs as a Ray actor (or in-process for the serial executor); the reward
stage talks to it through `LabelerProxy`, which implements the plain `Labeler` interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from opal_pipeline.data.schema import read_parquet
from opal_pipeline.preference.labelers import Labeler, OracleLabeler, OracleNoise, Query

LabelCall = Callable[[str, Sequence[Query], dict[str, Any]], list[float | None]]


@dataclass(frozen=True)
class LabelerSettings:
    """Who answers the sweep's queries (the workflow's `labeler`, `instruction`, `labeling`)."""

    kind: str = "oracle"  # oracle | human
    port: int = 8765
    instruction: str = ""
    undo_seconds: float = 2.0
    annotator: str = ""
    learn_from: tuple[str, ...] = ()
    host: str = "127.0.0.1"

    def service_kwargs(self) -> dict[str, Any]:
        """HumanLabelerService's keyword arguments (besides the store)."""
        return {"port": self.port, "instruction": self.instruction, "undo_seconds": self.undo_seconds,
                "annotator": self.annotator, "learn_from": self.learn_from, "host": self.host}


def local_store_root(store_root: str) -> str:
    """The local folder of a store (a remote store's local cache): where human answers live."""
    from opal_pipeline.store.artifact_store import ArtifactStore

    return str(ArtifactStore(store_root).root)


def make_labeler_service(settings: LabelerSettings | None, store_root: str) -> Any:
    """The service object behind `label(dataset_path, queries, context)` for these settings."""
    settings = settings or LabelerSettings()
    if settings.kind == "human":
        from opal_pipeline.labeling.service import HumanLabelerService

        return HumanLabelerService(local_store_root(store_root), artifacts=store_root, **settings.service_kwargs())
    if settings.kind != "oracle":
        raise ValueError(f"unknown labeler '{settings.kind}'; expected 'oracle' or 'human'")
    return LabelerService(store_root)


class LabelerService:
    """Answers queries on the dataset at `dataset_path` with the synthetic oracle (noisy when
    the context carries the reward stage's `oracle` settings).

    `store_root`: where a path from another node's cache of a remote store is fetched from
    (the path names the artifact: .../artifacts/<stage>/<key>/<file>)."""

    def __init__(self, store_root: str | None = None) -> None:
        self._oracles: dict[str, OracleLabeler] = {}
        self.store_root = store_root

    def label(self, dataset_path: str, queries: Sequence[Query],
              context: dict[str, Any] | None = None) -> list[float | None]:
        """`context` (stage name, query count...) is what a human labeler shows; only its
        `oracle` (noise settings) is read here."""
        noise = (context or {}).get("oracle")
        cache_key = f"{dataset_path}|{sorted(noise.items()) if noise else ''}"
        oracle = self._oracles.get(cache_key)
        if oracle is None:
            path = Path(dataset_path)
            if not path.is_file() and self.store_root:
                from opal_pipeline.store.artifact_store import ArtifactStore

                path = ArtifactStore(self.store_root).localize(path) or path
            oracle = OracleLabeler(read_parquet(path).gt_rewards, OracleNoise(**noise) if noise else None)
            self._oracles[cache_key] = oracle
        return oracle.label(queries)


class LabelerProxy:
    """A `Labeler` bound to one dataset; `call(dataset_path, queries, context)` reaches the service."""

    def __init__(self, call: LabelCall, dataset_path: Path, context: dict[str, Any] | None = None):
        self.call = call
        self.dataset_path = str(dataset_path)
        self.context = dict(context or {})

    def label(self, queries: Sequence[Query]) -> list[float | None]:
        return self.call(self.dataset_path, list(queries), self.context)


def query_context(params: Any) -> dict[str, Any]:
    """What a person sees about the reward stage asking (its RewardParams): its name and how
    many queries it asks."""
    context: dict[str, Any] = {"method": params.method, "seed": params.seed}
    if params.oracle:
        context["oracle"] = dict(params.oracle)
    context["stage"] = f"{params.method}/seed{params.seed}"
    context["total"] = int(params.initial_pairs) + int(params.rounds) * int(params.queries_per_round)
    return context


def proxy_factory(call: LabelCall) -> Callable[[Path, Any], Labeler]:
    """labeler_for(dataset_path, params) for StageContext."""
    return lambda dataset_path, params: LabelerProxy(call, dataset_path, query_context(params))


def waiting_status(dag: Any, done: set[str], before_reward: dict[str, set[str]]) -> dict[str, Any]:
    """What the page shows while no query waits: the stages still to run before a reward stage
    can ask (`before_reward`: reward key -> its upstream keys), and how far the sweep is."""
    open_rewards = [k for k in before_reward if k not in done]
    waiting = sorted({f"{dag.nodes[k].stage} {dag.nodes[k].label}" for r in open_rewards
                      for k in before_reward[r] if k not in done})
    message = ("the sweep is preparing the data the queries come from" if waiting else
               "the reward stages are running; queries appear here" if open_rewards else
               "every reward stage is done; nothing more to answer")
    return {"message": message, "done": len(done), "total": len(dag.nodes), "waiting_for": waiting}


def answers_by_annotator(store_root: str | Path, instruction: str) -> dict[str, dict[str, Any]]:
    """annotator -> {pair hash -> Answer} of a store's saved answers under `instruction`."""
    from opal_pipeline.labeling.answers import AnswerStore
    from opal_pipeline.labeling.service import ANSWERS_FILE, labels_dir

    path = labels_dir(local_store_root(str(store_root))) / ANSWERS_FILE
    if not path.is_file():
        return {}
    store = AnswerStore(path)
    try:
        return {n: {a.hash: a for a in store.all(n, instruction)} for n in store.annotators()}
    finally:
        store.close()


def agreement_of(first: dict[str, Any], second: dict[str, Any]) -> Any:
    from opal_pipeline.preference.agreement import agreement

    shared = sorted(set(first) & set(second))
    return agreement([first[h].label for h in shared],
                     [second[h].label_for(first[h].left_start, first[h].right_start) for h in shared])


def pair_agreement(store_root: str | Path, a: str, b: str, instruction: str = "") -> Any:
    """Agreement (preference/agreement.Agreement) of annotators `a` and `b` on the pairs both answered."""
    answers = answers_by_annotator(store_root, instruction)
    return agreement_of(answers.get(a, {}), answers.get(b, {}))


def annotator_agreement(store_root: str | Path, instruction: str = "") -> tuple[dict[str, float], list[str]]:
    """(metrics, printable lines): agreement (percent, Cohen's kappa) of every two annotators
    of a store on the pairs both answered under `instruction`."""
    import re

    answers = answers_by_annotator(store_root, instruction)
    names = sorted(answers)
    metrics: dict[str, float] = {}
    lines: list[str] = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            result = agreement_of(answers[a], answers[b])
            lines.append(result.describe(a or "anonymous", b or "anonymous"))
            if result.pairs:
                tag = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{a or 'anonymous'}_vs_{b or 'anonymous'}")
                metrics.update({k.replace("labels/", f"labels/{tag}/"): v for k, v in result.metrics().items()})
    return metrics, lines
