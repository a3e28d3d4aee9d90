"""Build the sweep's DAG: one node per distinct stage run, keyed by content.

Cells that share a stage (one dataset for every cell of a task, one query pool per seed,
one reward model for every algorithm trained on it) point at the same node, so it runs once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from opal_pipeline.config.schema import Experiment
from opal_pipeline.config.validate import as_dict
from opal_pipeline.config.workflow import SweepConfig
from opal_pipeline.preference.methods import QUERY_METHODS
from opal_pipeline.stages.registry import STAGES
from opal_pipeline.store.keys import derive_seed, file_sha256, stage_key


@dataclass(frozen=True)
class Node:
    """One stage run: its params and its inputs (role -> upstream key) fix its key.
    `options`: how it runs, never hashed (policy: `device`, `batched`, `group_size`; see orchestration/groups)."""

    stage: str
    params: dict[str, Any]
    inputs: dict[str, str]
    threads: int
    label: str
    key: str = ""
    options: dict[str, Any] = field(default_factory=dict)  # how it runs, not keyed (rl.device)
    unhashed: dict[str, Any] = field(default_factory=dict)  # handed to the stage, not keyed (a file's path)

    @property
    def seed(self) -> int:
        """Derived from (stage, experiment seed) only, so cells that differ in method or
        reward variant start from the same initialisation: comparisons are paired."""
        return derive_seed(self.stage, self.params.get("seed"))


@dataclass
class Cell:
    """One experiment of the grid and the node keys of its stages (stage -> key)."""

    experiment: Experiment
    nodes: dict[str, str] = field(default_factory=dict)
    random_eval: str = ""


@dataclass
class Dag:
    nodes: dict[str, Node] = field(default_factory=dict)  # key -> node, in topological order
    cells: list[Cell] = field(default_factory=list)

    def add(self, stage: str, params: dict[str, Any], inputs: dict[str, str], threads: int, label: str,
            *, options: dict[str, Any] | None = None, unhashed: dict[str, Any] | None = None) -> str:
        key = stage_key(stage, STAGES[stage].version, params, inputs)
        if key not in self.nodes:
            self.nodes[key] = Node(stage, params, dict(inputs), threads, label, key, options=dict(options or {}),
                                   unhashed=dict(unhashed or {}))
        return key

    def upstream(self, key: str) -> set[str]:
        """Every key `key` depends on, transitively."""
        seen: set[str] = set()
        stack = list(self.nodes[key].inputs.values())
        while stack:
            k = stack.pop()
            if k not in seen:
                seen.add(k)
                stack.extend(self.nodes[k].inputs.values())
        return seen


def _content_hash(path: Path) -> str:
    """sha256 of a file, or of a folder's files (a Minari dataset) in name order."""
    if path.is_file():
        return file_sha256(path)
    parts = [f"{p.relative_to(path)}:{file_sha256(p)}" for p in sorted(path.rglob("*")) if p.is_file()]
    return stage_key("folder", 1, {"files": parts}, {})


def transitions_params(task: str, experiment: Experiment) -> dict[str, Any]:
    """Keyed by the data recipe, not the task: tasks that share a recipe share its data."""
    from opal_pipeline.data.tasks import get_task

    cfg = experiment.settings.dataset
    if cfg.path:  # a user's file is keyed by its content, not its name
        path = Path(cfg.path).resolve()
        return {"path": str(path), "sha256": _content_hash(path)}
    recipe = get_task(task).data_recipe or task
    return {"recipe": recipe, "steps": cfg.steps, "seed": cfg.seed, "action_noise": cfg.action_noise}


def supervisor_params(experiment: Experiment) -> dict[str, Any]:
    spec = experiment.settings.dataset.supervisor
    if not spec:
        return {"supervisor": None}
    return {"supervisor": spec, "supervisor_sha256": file_sha256(spec.rsplit(":", 1)[0])}


def labels_source_params(sweep: SweepConfig) -> dict[str, Any]:
    """What the reward key holds about who labels: a labels file by its content; a person by
    annotator(s) and instruction (their answers' digest goes to the manifest); the oracle by
    its noise (nothing for the perfect oracle, whose keys stay as they were)."""
    if sweep.labels.path:
        from opal_pipeline.data.labels_file import labels_digest, read_labels

        table = read_labels(sweep.labels.path, sweep.labels.annotator)
        return {"labeler": "file", "labels": {"sha256": labels_digest(table), "annotator": sweep.labels.annotator}}
    if sweep.labeler == "human":
        return {"annotator": sweep.labeling.annotator, "learn_from": sorted(sweep.labeling.learn_from),
                "instruction": sweep.instruction}
    return sweep.oracle.key_params()


def get_task_recipe_label(task: str, experiment: Experiment) -> str:
    params = transitions_params(task, experiment)
    return Path(params["path"]).name if "path" in params else params["recipe"]


def build_dag(sweep: SweepConfig) -> Dag:
    """The DAG of every cell in `sweep`, shared stages deduplicated."""
    dag = Dag()
    for experiment in sweep.experiments():
        s = experiment.settings
        task, seed = experiment.task, experiment.seed
        cell = Cell(experiment)
        transitions = dag.add("transitions", transitions_params(task, experiment), {}, 1,
                              get_task_recipe_label(task, experiment))
        task_ref = sweep.task_ref(task)  # a name, or an inline task's entry (keys of named tasks unchanged)
        dataset = dag.add("dataset", {"task": task_ref, **supervisor_params(experiment)},
                          {"transitions": transitions}, 1, task)
        eval_params = {"task": task_ref, "episodes": s.evaluation.episodes, "max_steps": s.evaluation.max_steps,
                       "seed": s.evaluation.seed, **supervisor_params(experiment)}
        cell.random_eval = dag.add("evaluate", {**eval_params, "policy": "random"}, {}, 1, f"{task}/random-policy")
        cell.nodes["dataset"] = dataset
        policy_inputs = {"dataset": dataset}
        reward_source = experiment.method
        if experiment.method in QUERY_METHODS:
            method = QUERY_METHODS[experiment.method]
            pool = dag.add("query_pool", {**as_dict(s.queries), "seed": seed}, {"dataset": dataset}, 1,
                           f"{task}/seed{seed}")
            reward_params = {**as_dict(s.reward), "method": method.name, "model": method.model,
                             "acquisition": method.acquisition, "seed": seed, "labeler": sweep.labeler,
                             **labels_source_params(sweep)}
            reward_params.pop("threads")
            reward_params.pop("policy_rounds")  # every round's model is saved; this picks relabels
            if method.model == "dropout":
                # The query-time mask sampler changed (16-bit masks); keyed so that dropout
                # rewards cached with the old sampler are recomputed, ensemble ones kept.
                reward_params["dropout_sampler"] = 2
            label = f"{task}/{method.name}/seed{seed}"
            reward = dag.add("reward", reward_params, {"dataset": dataset, "pool": pool}, s.reward.threads, label,
                             unhashed={"labels_path": sweep.labels.path} if sweep.labels.path else None)
            round_label = label if experiment.round is None else f"{label}/round{experiment.round}"
            rewards = dag.add("relabel", {"round": experiment.round}, {"dataset": dataset, "reward": reward},
                              s.reward.threads, round_label)
            cell.nodes.update(query_pool=pool, reward=reward, relabel=rewards)
            policy_inputs["rewards"] = rewards
            reward_source = "learned"
        rl = s.rl
        policy_params = {"algorithm": experiment.algorithm, "algorithm_params": rl.params.get(experiment.algorithm) or {},
                         "updates": rl.updates, "batch_size": rl.batch_size, "normalize_reward": rl.normalize_reward,
                         "replay_buffer": rl.replay_buffer, "log_every": rl.log_every, "reward_source": reward_source,
                         "seed": seed}
        policy = dag.add("policy", policy_params, policy_inputs, rl.threads, experiment.name,
                         options={"device": rl.device, "batched": rl.batched_policies,
                                  "group_size": rl.group_size})
        cell.nodes["policy"] = policy
        cell.nodes["evaluate"] = dag.add("evaluate", eval_params, {"policy": policy}, 1, experiment.name)
        dag.cells.append(cell)
    return dag
