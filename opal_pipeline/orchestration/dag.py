"""Build the sweep's DAG: one node per distinct stage run, keyed by content.

Cells that share a stage (one dataset for every cell of a task, one query pool per seed,
one reward model for every algorithm trained on it) point at the same node, so it runs once.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from opal_pipeline.config.schema import Experiment
from opal_pipeline.config.workflow import SweepConfig
from opal_pipeline.preference.methods import QUERY_METHODS
from opal_pipeline.stages.dataset import DatasetParams
from opal_pipeline.stages.evaluate import EvaluateParams
from opal_pipeline.stages.params import StageParams
from opal_pipeline.stages.policy import PolicyParams
from opal_pipeline.stages.query_pool import QueryPoolParams
from opal_pipeline.stages.registry import STAGES
from opal_pipeline.stages.relabel import RelabelParams
from opal_pipeline.stages.reward import RewardParams
from opal_pipeline.stages.transitions import TransitionsParams
from opal_pipeline.store.keys import derive_seed, file_sha256, stage_key


@dataclass(frozen=True)
class Node:
    """One stage run: its typed params (the keyed fields of them, stages/params.py) and its
    inputs (role -> upstream key) fix its key. `options`: how it runs, never hashed (policy:
    `device`, `batched`, `group_size`; see orchestration/groups)."""

    stage: str
    params: StageParams
    inputs: dict[str, str]
    threads: int
    label: str
    key: str = ""
    options: dict[str, Any] = field(default_factory=dict)  # how it runs, not keyed (rl.device)

    @property
    def seed(self) -> int:
        """Derived from (stage, experiment seed) only, so cells that differ in method or
        reward variant start from the same initialisation: comparisons are paired."""
        return derive_seed(self.stage, getattr(self.params, "seed", None))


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

    def add(self, stage: str, params: StageParams, inputs: dict[str, str], threads: int, label: str,
            *, options: dict[str, Any] | None = None) -> str:
        key = node_key(stage, params, inputs)
        if key not in self.nodes:
            self.nodes[key] = Node(stage, params, dict(inputs), threads, label, key, options=dict(options or {}))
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


def node_key(stage: str, params: StageParams, inputs: dict[str, str]) -> str:
    """sha256 of the stage's version, the keyed fields of its params and its inputs' keys."""
    definition = STAGES[stage]
    if not isinstance(params, definition.params):
        raise TypeError(f"stage '{stage}' takes {definition.params.__name__}, got {type(params).__name__}")
    return stage_key(stage, definition.version, params.key_fields(), inputs)


def _content_hash(path: Path) -> str:
    """sha256 of a file, or of a folder's files (a Minari dataset) in name order."""
    if path.is_file():
        return file_sha256(path)
    parts = [f"{p.relative_to(path)}:{file_sha256(p)}" for p in sorted(path.rglob("*")) if p.is_file()]
    return stage_key("folder", 1, {"files": parts}, {})


def transitions_params(task: str, experiment: Experiment) -> TransitionsParams:
    """Keyed by the data recipe, not the task: tasks that share a recipe share its data."""
    from opal_pipeline.data.tasks import get_task

    cfg = experiment.settings.dataset
    if cfg.path:  # a user's file is keyed by its content, not its name
        path = Path(cfg.path).resolve()
        return TransitionsParams(path=str(path), sha256=_content_hash(path))
    recipe = get_task(task).data_recipe or task
    return TransitionsParams(recipe=recipe, steps=cfg.steps, seed=cfg.seed, action_noise=cfg.action_noise)


def supervisor_params(experiment: Experiment) -> dict[str, Any]:
    """The supervisor fields of the dataset and evaluate params (None: the task's own truth)."""
    spec = experiment.settings.dataset.supervisor
    if not spec:
        return {"supervisor": None}
    return {"supervisor": spec, "supervisor_sha256": file_sha256(spec.rsplit(":", 1)[0])}


def labels_source_params(sweep: SweepConfig) -> dict[str, Any]:
    """The reward params' fields about who labels: a labels file by its content; a person by
    annotator(s) and instruction (their answers' digest goes to the manifest); the oracle by
    its noise (nothing for the perfect oracle, whose keys stay as they were)."""
    if sweep.labels.path:
        from opal_pipeline.data.labels_file import labels_digest, read_labels

        table = read_labels(sweep.labels.path, sweep.labels.annotator)
        return {"labeler": "file", "labels": {"sha256": labels_digest(table), "annotator": sweep.labels.annotator},
                "labels_path": sweep.labels.path}
    if sweep.labeler == "human":
        return {"labeler": "human", "annotator": sweep.labeling.annotator,
                "learn_from": sorted(sweep.labeling.learn_from), "instruction": sweep.instruction}
    return {"labeler": sweep.labeler, **sweep.oracle.key_params()}


def get_task_recipe_label(task: str, experiment: Experiment) -> str:
    params = transitions_params(task, experiment)
    return Path(params.path).name if params.path else params.recipe


def build_dag(sweep: SweepConfig) -> Dag:
    """The DAG of every cell in `sweep`, shared stages deduplicated."""
    dag = Dag()
    for experiment in sweep.experiments():
        s, task = experiment.settings, experiment.task
        cell = Cell(experiment)
        transitions = dag.add("transitions", transitions_params(task, experiment), {}, 1,
                              get_task_recipe_label(task, experiment))
        task_ref = sweep.task_ref(task)  # a name, or an inline task's entry (keys of named tasks unchanged)
        dataset = dag.add("dataset", DatasetParams(task=task_ref, **supervisor_params(experiment)),
                          {"transitions": transitions}, 1, task)
        eval_fields = {"task": task_ref, "episodes": s.evaluation.episodes, "max_steps": s.evaluation.max_steps,
                       "seed": s.evaluation.seed, **supervisor_params(experiment)}
        cell.random_eval = dag.add("evaluate", EvaluateParams(**eval_fields, policy="random"), {}, 1,
                                   f"{task}/random-policy")
        cell.nodes["dataset"] = dataset
        policy_inputs = {"dataset": dataset}
        reward_source = experiment.method
        if experiment.method in QUERY_METHODS:
            cell.nodes.update(_reward_nodes(dag, sweep, experiment, dataset))
            policy_inputs["rewards"] = cell.nodes["relabel"]
            reward_source = "learned"
        policy = dag.add("policy", _policy_params(experiment, reward_source), policy_inputs, s.rl.threads,
                         experiment.name, options={"device": s.rl.device, "batched": s.rl.batched_policies,
                                                   "group_size": s.rl.group_size})
        cell.nodes["policy"] = policy
        cell.nodes["evaluate"] = dag.add("evaluate", EvaluateParams(**eval_fields), {"policy": policy}, 1,
                                         experiment.name)
        dag.cells.append(cell)
    return dag


def _reward_nodes(dag: Dag, sweep: SweepConfig, experiment: Experiment, dataset: str) -> dict[str, str]:
    """The query pool, reward and relabel nodes of a cell with a learned reward (stage -> key)."""
    s, task, seed = experiment.settings, experiment.task, experiment.seed
    method = QUERY_METHODS[experiment.method]
    pool = dag.add("query_pool", QueryPoolParams(**as_fields(s.queries), seed=seed), {"dataset": dataset}, 1,
                   f"{task}/seed{seed}")
    schedule = as_fields(s.reward)
    output = schedule.pop("dropout_output")
    dead_head = schedule.pop("dropout_dead_head")
    params = RewardParams(**schedule, method=method.name, model=method.model,
                          acquisition=method.acquisition, seed=seed, **labels_source_params(sweep),
                          dropout_output=output if method.model == "dropout" and output != "linear" else None,
                          dropout_dead_head=dead_head if method.model == "dropout" and dead_head != "keep" else None,
                          dropout_sampler=2 if method.model == "dropout" else None)
    label = f"{task}/{method.name}/seed{seed}"
    reward = dag.add("reward", params, {"dataset": dataset, "pool": pool}, s.reward.threads, label)
    round_label = label if experiment.round is None else f"{label}/round{experiment.round}"
    relabel = dag.add("relabel", RelabelParams(round=experiment.round), {"dataset": dataset, "reward": reward},
                      s.reward.threads, round_label)
    return {"query_pool": pool, "reward": reward, "relabel": relabel}


def _policy_params(experiment: Experiment, reward_source: str) -> PolicyParams:
    rl = experiment.settings.rl
    return PolicyParams(algorithm=experiment.algorithm, algorithm_params=rl.params.get(experiment.algorithm) or {},
                        updates=rl.updates, batch_size=rl.batch_size, normalize_reward=rl.normalize_reward,
                        replay_buffer=rl.replay_buffer, reward_source=reward_source, seed=experiment.seed,
                        log_every=rl.log_every, checkpoint_every=rl.checkpoint_every)


def as_fields(section: Any) -> dict[str, Any]:
    """A config section's fields as they are (not copied to plain data): the params built from
    it are typed like the section."""
    return {f.name: getattr(section, f.name) for f in fields(section)}
