"""The labeler behind the reward stage: one object that answers queries for any dataset.

`LabelerService` runs as a Ray actor (or in-process for the serial executor); the reward
stage talks to it through `LabelerProxy`, which implements the plain `Labeler` interface.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from opal_pipeline.data.schema import read_parquet
from opal_pipeline.preference.labelers import Labeler, OracleLabeler, Query

LabelCall = Callable[[str, Sequence[Query], dict[str, Any]], list[float | None]]


@dataclass(frozen=True)
class LabelerSettings:
    """Who answers the sweep's queries (the workflow's `labeler`, `instruction`, `labeling`)."""

    kind: str = "oracle"  # oracle | human
    port: int = 8765
    instruction: str = ""
    undo_seconds: float = 2.0


def local_store_root(store_root: str) -> str:
    """The local folder of a store (a remote store's local cache): where human answers live."""
    from opal_pipeline.store.artifact_store import ArtifactStore

    return str(ArtifactStore(store_root).root)


def make_labeler_service(settings: LabelerSettings | None, store_root: str) -> Any:
    """The service object behind `label(dataset_path, queries, context)` for these settings."""
    settings = settings or LabelerSettings()
    if settings.kind == "human":
        from opal_pipeline.labeling.service import HumanLabelerService

        return HumanLabelerService(local_store_root(store_root), port=settings.port,
                                   instruction=settings.instruction, undo_seconds=settings.undo_seconds,
                                   artifacts=store_root)
    if settings.kind != "oracle":
        raise ValueError(f"unknown labeler '{settings.kind}'; expected 'oracle' or 'human'")
    return LabelerService(store_root)


class LabelerService:
    """Answers queries on the dataset at `dataset_path` with the synthetic oracle.

    `store_root`: where a path from another node's cache of a remote store is fetched from
    (the path names the artifact: .../artifacts/<stage>/<key>/<file>)."""

    def __init__(self, store_root: str | None = None) -> None:
        self._oracles: dict[str, OracleLabeler] = {}
        self.store_root = store_root

    def label(self, dataset_path: str, queries: Sequence[Query],
              context: dict[str, Any] | None = None) -> list[float | None]:
        """`context` (stage name, query count...) is what a human labeler shows; unused here."""
        oracle = self._oracles.get(dataset_path)
        if oracle is None:
            path = Path(dataset_path)
            if not path.is_file() and self.store_root:
                from opal_pipeline.store.artifact_store import ArtifactStore

                path = ArtifactStore(self.store_root).localize(path) or path
            oracle = OracleLabeler(read_parquet(path).gt_rewards)
            self._oracles[dataset_path] = oracle
        return oracle.label(queries)


class LabelerProxy:
    """A `Labeler` bound to one dataset; `call(dataset_path, queries, context)` reaches the service."""

    def __init__(self, call: LabelCall, dataset_path: Path, context: dict[str, Any] | None = None):
        self.call = call
        self.dataset_path = str(dataset_path)
        self.context = dict(context or {})

    def label(self, queries: Sequence[Query]) -> list[float | None]:
        return self.call(self.dataset_path, list(queries), self.context)


def query_context(params: dict[str, Any]) -> dict[str, Any]:
    """What a person sees about the reward stage asking: its name and how many queries it asks."""
    context: dict[str, Any] = {"method": params.get("method", ""), "seed": params.get("seed")}
    context["stage"] = f"{params.get('method', 'reward')}/seed{params.get('seed')}"
    if "initial_pairs" in params and "rounds" in params:
        per_round = int(params.get("queries_per_round", 1))
        context["total"] = int(params["initial_pairs"]) + int(params["rounds"]) * per_round
    return context


def proxy_factory(call: LabelCall) -> Callable[[Path, dict[str, Any]], Labeler]:
    """labeler_for(dataset_path, params) for StageContext."""
    return lambda dataset_path, params: LabelerProxy(call, dataset_path, query_context(params))
