"""A workflow file (plus `--set` overrides) -> a validated SweepConfig and its grid.

Layers, lowest first: the section defaults in `schema.py`, the task's own defaults,
the workflow's sections, then the workflow's `overrides: {TASK: {section: ...}}`.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from opal_pipeline.config.protocols import DEFAULT_PROTOCOL, check_protocol, protocol_overrides, protocol_preset
from opal_pipeline.config.protocols import deep_merge as _deep_merge
from opal_pipeline.config.schema import (
    SECTION_NAMES,
    Experiment,
    LabelsConfig,
    OracleConfig,
    RewardConfig,
    StageSettings,
)
from opal_pipeline.config.validate import Where, as_dict, build, coerce, doc_field, unknown_key_error
from opal_pipeline.config.yaml_source import (
    ConfigError,
    apply_override,
    load_yaml_with_lines,
    parse_override,
)

TOP_LEVEL_DOCS = {
    "name": "the sweep's name (defaults to the file's stem); names the MLflow parent run",
    "description": "free text shown in MLflow",
    "tasks": "task names (opal-pipe datasets list), or inline tasks {name, env: gymnasium id | "
             "module:function | none, episode_steps, env_kwargs} whose data is dataset.path",
    "methods": "query methods: random, ensemble-disagreement, ensemble-infogain, dropout-disagreement, dropout-infogain",
    "baselines": "reward variants without preferences: gt, zero, avg",
    "gt_normalizer": "with methods, also train the gt policies their normalized scores need (default true; "
                     "false: another part supplies them, e.g. one committed under docs/results/data)",
    "algorithms": "offline RL algorithms, e.g. [awr]",
    "seeds": "experiment seeds",
    "labeler": "who answers queries: oracle or human",
    "instruction": "what the labeler is asked to prefer (shown to a person)",
    "labeling": "the human labeler: {annotator: NAME, learn_from: [A, B], host: 127.0.0.1, port: 8765, undo_seconds: 2.0}",
    "oracle": "the synthetic labeler's noise: {beta, mistake, skip, equal, gamma, seed} (B-Pref's teachers)",
    "labels": "preference labels from a file instead of a labeler: {path: FILE.csv|.parquet, annotator: NAME}",
    "overrides": "per-task section overrides: {TASK: {reward: {...}, ...}}",
    "protocol": "settings preset under the sections: opal (default) or paper (the authors' code); docs/protocol.md",
    **{s: f"the {s} section" for s in SECTION_NAMES},
}
LABELERS = ("oracle", "human")


@dataclass(frozen=True)
class LabelingConfig:
    """The human labeler's page (labeler: human); not part of any stage key."""

    port: int = doc_field(8765, "the page's port on 127.0.0.1 (0 = any free port; `opal-pipe label` prints it)")
    undo_seconds: float = doc_field(2.0, "how long an answer may still be undone before the learner takes it")
    annotator: str = doc_field("", "who answers (answers and reward models are kept apart per annotator; '' = anonymous)")
    learn_from: list[str] = doc_field([], "learn from the majority of these annotators' answers (the annotator asks the rest)")
    host: str = doc_field("127.0.0.1", "address the page binds; any other than loopback gets a random token (?token=)")

    def check(self, where: Where) -> None:
        if self.learn_from and self.annotator not in self.learn_from:
            raise ConfigError(f"{where.child('learn_from').describe()}: the annotator '{self.annotator}' must be one "
                              f"of {self.learn_from}: they answer the pairs none of them has answered")
        if len(set(self.learn_from)) != len(self.learn_from):
            raise ConfigError(f"{where.child('learn_from').describe()}: an annotator is listed twice")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"{where.child('port').describe()}: got {self.port}; expected 0..65535")
        if self.undo_seconds < 0:
            raise ConfigError(f"{where.child('undo_seconds').describe()}: got {self.undo_seconds}; "
                              f"expected >= 0")


@dataclass(frozen=True)
class SweepConfig:
    """A validated workflow: the grid and the resolved settings of every task."""

    name: str
    description: str
    source: str
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    baselines: tuple[str, ...]
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    labeler: str
    instruction: str
    settings: dict[str, StageSettings]  # task -> resolved sections
    labeling: LabelingConfig = LabelingConfig()
    oracle: OracleConfig = OracleConfig()
    labels: LabelsConfig = LabelsConfig()
    inline_tasks: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)  # name -> entry
    protocol: str = DEFAULT_PROTOCOL
    protocol_overrides: tuple[str, ...] = ()  # preset keys the workflow set otherwise (MLflow tag)

    def task_ref(self, task: str) -> str | dict[str, Any]:
        """What stages are given to find `task`: its name, or its resolved inline entry."""
        return self.inline_tasks.get(task, task)

    def experiments(self) -> list[Experiment]:
        """One Experiment per (task, method or baseline, algorithm, seed), plus one per extra
        policy round of each query method (reward.policy_rounds); a query method's last-round
        cell is left out under reward.last_round_policy: false."""
        cells = []
        for task in self.tasks:
            settings = self.settings[task]
            extra = settings.reward.earlier_policy_rounds
            last = [None] if settings.reward.last_round_policy else []
            for method in (*self.methods, *self.baselines):
                rounds = [*last, *extra] if method in self.methods else [None]
                cells += [Experiment(task, method, algorithm, seed, settings, r)
                          for r in rounds for algorithm in self.algorithms for seed in self.seeds]
        return cells

    def resolved(self) -> dict[str, Any]:
        """The JSON-able resolved config: what is logged and what the sweep key hashes."""
        return {
            "name": self.name,
            "tasks": list(self.tasks),
            "methods": list(self.methods),
            "baselines": list(self.baselines),
            "algorithms": list(self.algorithms),
            "seeds": list(self.seeds),
            "labeler": self.labeler,
            "protocol": self.protocol,
            "protocol_overrides": list(self.protocol_overrides),
            "settings": {task: as_dict(s) for task, s in self.settings.items()},
            **self.oracle.key_params(),
            **({"labels": as_dict(self.labels)} if self.labels.path else {}),
            **({"annotator": self.labeling.annotator} if self.labeling.annotator else {}),
            **({"instruction": self.instruction} if self.instruction and self.labeler == "human" else {}),
            **({"inline_tasks": self.inline_tasks} if self.inline_tasks else {}),
        }


def _names(raw: Any, key: str, valid: list[str], where: Where, allow_empty: bool = False) -> tuple[str, ...]:
    names = coerce(raw, list[str], where.child(key), TOP_LEVEL_DOCS[key])
    if not names and not allow_empty:
        raise ConfigError(f"{where.child(key).describe()}: the list is empty; expected at least one of {valid}")
    for name in names:
        if name not in valid:
            close = difflib.get_close_matches(name, valid, n=1, cutoff=0.5)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise ConfigError(
                f"{where.child(key).describe()}: unknown name '{name}'; {hint}expected one of {', '.join(valid)}"
            )
    if len(set(names)) != len(names):
        raise ConfigError(f"{where.child(key).describe()}: a name is listed twice")
    return names


def _sections(raw: dict[str, Any], where: Where) -> dict[str, Any]:
    sections = {}
    for key, value in raw.items():
        if key not in SECTION_NAMES:
            raise unknown_key_error(str(key), list(SECTION_NAMES), where)
        if not isinstance(value, dict):
            raise ConfigError(f"{where.child(key).describe()}: got {value!r}; expected a mapping")
        sections[key] = value
    return sections


def _check_dataset_file(path: str, where: Where):
    """Read and validate a user's dataset now, so a bad file fails before any work starts;
    returns the TransitionDataset."""
    from opal_pipeline.data.loading import load_any
    from opal_pipeline.data.schema import DatasetError

    if not Path(path).exists():
        raise ConfigError(f"{where.describe()}: no such file or folder '{path}'")
    try:
        return load_any(Path(path))
    except DatasetError as err:
        raise ConfigError(f"{where.describe()}: {err}") from None


def _dims(ref: str | dict[str, Any], data) -> tuple[int, int]:
    """(D, A) of a task: its data's when it has a file, else its env's."""
    from opal_pipeline.data.tasks import get_task

    if data is not None:
        return data.obs_dim, data.act_dim
    probe = get_task(ref).make_env(None)
    dims = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    return dims


def _resolve_supervisor(spec: str, dims: tuple[int, int], workflow: Path, where: Where) -> str:
    """Check `spec` now (before any work) and return it as 'ABSOLUTE_FILE.py:function', so
    that every worker imports the same file whatever its working folder."""
    import inspect

    from opal_pipeline.data.supervisors import SupervisorError, load_supervisor

    obs_dim, act_dim = dims
    try:
        supervisor = load_supervisor(spec, workflow.resolve().parent, obs_dim, act_dim)
    except SupervisorError as err:
        raise ConfigError(f"{where.describe()}: {err}") from None
    if supervisor.kind != "transition":
        raise ConfigError(f"{where.describe()}: '{spec}' compares snippets; a workflow's supervisor must score "
                          f"transitions (score(next_observations[, actions[, observations]]) -> (N,))")
    source = inspect.getsourcefile(supervisor.function)
    return f"{Path(source).resolve()}:{spec.split(':')[1]}"


def _inline_entry(raw: dict[str, Any], workflow: Path, where: Where) -> dict[str, Any]:
    """A validated inline task entry, its env resolved: gymnasium id (checked to exist),
    'ABSOLUTE_FILE.py:function' or 'none' (see evaluation/envs.py)."""
    from opal_pipeline.data.tasks import INLINE_KEYS, NO_ENV, TASKS
    from opal_pipeline.evaluation.envs import EnvSpecError, _make_registered, is_factory, resolve_factory

    for key in raw:
        if key not in INLINE_KEYS:
            raise unknown_key_error(str(key), list(INLINE_KEYS), where)
    for key in ("name", "env"):
        if not isinstance(raw.get(key), str) or not raw[key]:
            raise ConfigError(f"{where.child(key).describe()}: got {raw.get(key)!r}; expected a non-empty string")
    name, env = raw["name"], raw["env"]
    if name in TASKS:
        raise ConfigError(f"{where.child('name').describe()}: '{name}' is a built-in task; give an inline task "
                          f"its own name")
    steps = raw.get("episode_steps")
    if steps is not None and (not isinstance(steps, int) or isinstance(steps, bool) or steps <= 0):
        raise ConfigError(f"{where.child('episode_steps').describe()}: got {steps!r}; expected a positive integer")
    kwargs = raw.get("env_kwargs") or {}
    if not isinstance(kwargs, dict):
        raise ConfigError(f"{where.child('env_kwargs').describe()}: got {kwargs!r}; expected a mapping")
    try:
        if env != NO_ENV and is_factory(env):
            env = resolve_factory(env, workflow.resolve().parent)
        elif env != NO_ENV:
            probe = _make_registered(env, kwargs, steps)  # an unknown id fails here, before any work
            steps = steps or (probe.spec.max_episode_steps if probe.spec else None)
            probe.close()
    except EnvSpecError as err:
        raise ConfigError(f"{where.child('env').describe()}: {err}") from None
    return {"name": name, "env": env, "episode_steps": steps, "env_kwargs": kwargs}


def _tasks(data: dict[str, Any], workflow: Path, where: Where) -> tuple[tuple[str, ...], dict[str, dict[str, Any]]]:
    """The task names and the resolved inline entries of `tasks:` (mappings among the names).
    Without `tasks:`, the task recorded in the file named by `dataset.path`."""
    from opal_pipeline.data.tasks import TASKS

    raw = data.get("tasks")
    if raw is None and isinstance(data.get("dataset"), dict) and data["dataset"].get("path"):
        raw = [_recorded_task(data["dataset"]["path"], where.child("dataset").child("path"))]
    if not isinstance(raw, list):
        raise ConfigError(f"{where.child('tasks').describe()}: got {raw!r}; expected a list of task names "
                          f"or inline tasks {{name, env, episode_steps, env_kwargs}}")
    inline = {}
    names = []
    for i, entry in enumerate(raw):
        if isinstance(entry, dict):
            resolved = _inline_entry(entry, workflow, where.child("tasks").child(str(i)))
            inline[resolved["name"]] = resolved
            for key in ("env", "name"):  # later checks name the entry by its task name
                if ("tasks", str(i), key) in where.lines:
                    where.lines[("tasks", resolved["name"], key)] = where.lines[("tasks", str(i), key)]
            names.append(resolved["name"])
        else:
            names.append(entry)
    valid = sorted({*TASKS, *inline})
    return _names(names, "tasks", valid, where), inline


def _listed_names(raw: Any) -> set[str]:
    """The task names a workflow file's own `tasks:` lists (names, or inline entries' names), before
    any `--set`; nothing is validated here (`_tasks` does that for the tasks in force)."""
    if not isinstance(raw, list):
        return set()
    return {str(entry.get("name")) if isinstance(entry, dict) else str(entry) for entry in raw}


def _recorded_task(path: str, where: Where) -> Any:
    """The task a dataset file records (built-in name or inline entry); ConfigError if none."""
    from opal_pipeline.data.loading import file_task
    from opal_pipeline.data.schema import DatasetError

    try:
        task = file_task(path)
    except DatasetError as err:
        raise ConfigError(f"{where.describe()}: {err}") from None
    if task is None:
        raise ConfigError(f"{where.describe()}: '{path}' records no task; name one under 'tasks:'")
    return task


def _check_env(ref: str | dict[str, Any], data, where: Where) -> None:
    """An inline task's env must build and match the data's observation and action widths."""
    from opal_pipeline.data.tasks import get_task
    from opal_pipeline.evaluation.envs import EnvSpecError, check_spaces

    spec = get_task(ref)
    if not isinstance(ref, dict) or not spec.has_env or data is None:
        return
    try:
        env = spec.make_env(None)
        try:
            check_spaces(env, data.obs_dim, data.act_dim, ref["env"])
        finally:
            env.close()
    except EnvSpecError as err:
        raise ConfigError(f"{where.describe()}: {err}") from None


def _check_truth(task: str, truth: bool, data: dict[str, Any], labeler: str, where: Where) -> None:
    """Data without a reward and without a supervisor needs answers from a person or a file."""
    labels = data.get("labels")
    from_file = isinstance(labels, dict) and bool(labels.get("path"))
    if not truth and labeler != "human" and not from_file:
        raise ConfigError(f"{where.describe()}: task '{task}': its data has no reward column (gt_rewards) and no "
                          f"dataset.supervisor, so no oracle can answer; set labeler: human, import labels "
                          f"(labels.path) or give dataset.supervisor")


def _check_policy_rounds(task: str, reward: RewardConfig, methods: tuple[str, ...], where: Where) -> None:
    """A query method needs at least one policy: the last round's or an earlier round's."""
    if methods and not reward.last_round_policy and not reward.earlier_policy_rounds:
        raise ConfigError(f"{where.child('reward').child('last_round_policy').describe()}: task '{task}': false "
                          f"leaves the query methods {list(methods)} no policy; list earlier rounds in "
                          f"reward.policy_rounds (below {reward.rounds}) or set it true")


def _seeds(data: dict[str, Any], where: Where) -> list[int]:
    seeds = coerce(data.get("seeds", [0, 1, 2]), list[int], where.child("seeds"), TOP_LEVEL_DOCS["seeds"])
    if not seeds:
        raise ConfigError(f"{where.child('seeds').describe()}: the list is empty; expected at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{where.child('seeds').describe()}: a seed is listed twice")
    return seeds


def _labeler(data: dict[str, Any], where: Where) -> str:
    labeler = coerce(data.get("labeler", "oracle"), str, where.child("labeler"), TOP_LEVEL_DOCS["labeler"])
    if labeler not in LABELERS:
        raise ConfigError(f"{where.child('labeler').describe()}: got '{labeler}'; expected one of {LABELERS}")
    return labeler


def _baselines(data: dict[str, Any], methods: tuple[str, ...], truthless: list[str], where: Where) -> tuple[str, ...]:
    """The reward baselines; gt and avg need a ground truth, so tasks without one drop them."""
    from opal_pipeline.preference.methods import REWARD_BASELINES

    default = ["zero"] if truthless else ["gt", "zero"]
    baselines = _names(data.get("baselines", default), "baselines", list(REWARD_BASELINES), where, allow_empty=True)
    needing = [b for b in baselines if b in ("gt", "avg")]
    if truthless and needing:
        raise ConfigError(f"{where.child('baselines').describe()}: {needing} need a ground-truth reward, which "
                          f"task(s) {truthless} do not have (no gt_rewards column, no dataset.supervisor)")
    gt_normalizer = coerce(data.get("gt_normalizer", True), bool, where.child("gt_normalizer"),
                           TOP_LEVEL_DOCS["gt_normalizer"])
    if methods and gt_normalizer and "gt" not in baselines and not truthless:
        baselines = ("gt", *baselines)  # normalized scores need the ground-truth policy
    return baselines


def load_sweep(path: Path | str, overrides: list[str] | tuple[str, ...] = ()) -> SweepConfig:
    """Read, override, validate and resolve a workflow; ConfigError before any work starts."""
    data, lines = load_yaml_with_lines(Path(path))
    return sweep_from_mapping(data, Path(path), overrides, lines)


# About 70 lines: one validation pass in the order the errors should come (keys, tasks, methods,
# sections, overrides), each step a call; splitting it would scatter that order over helpers.
def sweep_from_mapping(data: dict[str, Any], path: Path, overrides: list[str] | tuple[str, ...] = (),
                       lines: dict[tuple[str, ...], int] | None = None) -> SweepConfig:
    """Validate a workflow given as a mapping; `path` names it in errors and anchors relative paths."""
    from opal_pipeline.preference.methods import QUERY_METHODS
    from opal_pipeline.rl.registry import ALGORITHMS

    data = copy.deepcopy(data)
    listed_in_file = _listed_names(data.get("tasks"))
    lines = dict(lines or {})
    for text in overrides:
        parts, value = parse_override(text)
        apply_override(data, parts, value)
        lines.setdefault(parts, 0)
    where = Where(str(path), lines)
    for key in data:
        if key not in TOP_LEVEL_DOCS:
            raise unknown_key_error(str(key), list(TOP_LEVEL_DOCS), where)

    tasks, inline = _tasks(data, path, where)
    methods = _names(data.get("methods", []), "methods", list(QUERY_METHODS), where, allow_empty=True)
    algorithms = _names(data.get("algorithms", ["awr"]), "algorithms", sorted(ALGORITHMS), where)
    seeds, labeler = _seeds(data, where), _labeler(data, where)
    protocol = check_protocol(data.get("protocol", DEFAULT_PROTOCOL), where.child("protocol"))
    presets = {task: protocol_preset(protocol, task, where.child("protocol")) for task in tasks}
    base = _sections({k: v for k, v in data.items() if k in SECTION_NAMES}, where)
    build(StageSettings, base, where)  # report errors against the workflow's own lines
    per_task = data.get("overrides") or {}
    if not isinstance(per_task, dict):
        raise ConfigError(f"{where.child('overrides').describe()}: expected a mapping of task -> sections")
    for task in list(per_task):
        if task not in tasks and task in listed_in_file:
            del per_task[task]  # `--set tasks=[...]` narrowed the file's tasks: their overrides go with them
        elif task not in tasks:
            raise ConfigError(
                f"{where.child('overrides').child(str(task)).describe()}: task '{task}' is not in 'tasks' {list(tasks)}"
            )
    settings, truthless = {}, []
    for task in tasks:
        task_where = where.child("overrides").child(task)
        resolved, truth = _task_settings(inline.get(task, task), presets[task], base, per_task.get(task), algorithms, path,
                                         task_where if task in per_task else where, where)
        _check_truth(task, truth, data, labeler, where.child("labeler"))
        if not truth:
            truthless.append(task)
        settings[task] = resolved
        _check_policy_rounds(task, resolved.reward, methods, task_where if task in per_task else where)
    baselines = _baselines(data, methods, truthless, where)
    if not methods and not baselines:
        raise ConfigError(f"{where.describe()}: 'methods' and 'baselines' are both empty; the grid has no cell")
    labels = coerce(data.get("labels") or {}, LabelsConfig, where.child("labels"), TOP_LEVEL_DOCS["labels"])
    if labels.path:
        labels = _check_labels_file(labels, path, labeler, settings, where.child("labels").child("path"))

    return SweepConfig(
        name=coerce(data.get("name", path.stem), str, where.child("name")),
        description=coerce(data.get("description", ""), str, where.child("description")),
        source=str(path),
        tasks=tasks,
        methods=methods,
        baselines=baselines,
        algorithms=algorithms,
        seeds=tuple(seeds),
        labeler=labeler,
        instruction=coerce(data.get("instruction", ""), str, where.child("instruction")),
        settings=settings,
        labeling=coerce(data.get("labeling") or {}, LabelingConfig, where.child("labeling"),
                        TOP_LEVEL_DOCS["labeling"]),
        oracle=coerce(data.get("oracle") or {}, OracleConfig, where.child("oracle"), TOP_LEVEL_DOCS["oracle"]),
        labels=labels,
        inline_tasks=inline,
        protocol=protocol,
        protocol_overrides=protocol_overrides(presets, {t: as_dict(s) for t, s in settings.items()}, algorithms),
    )


def _check_labels_file(labels: LabelsConfig, workflow: Path, labeler: str, settings: dict[str, StageSettings],
                       where: Where) -> LabelsConfig:
    """Read and check a labels file now (rows inside every task's data), before any work; the
    path is made absolute (relative paths are next to the workflow)."""
    from opal_pipeline.data.labels_file import LabelsFileError, check_rows_fit, read_labels

    if labeler == "human":
        raise ConfigError(f"{where.describe()}: a labels file replaces the labeler; drop 'labeler: human'")
    target = Path(labels.path)
    target = target if target.is_absolute() else (workflow.resolve().parent / target)
    try:
        table = read_labels(target, labels.annotator)
        for task, resolved in settings.items():
            check_rows_fit(table, _data_rows(resolved), f"task '{task}'")
    except LabelsFileError as err:
        raise ConfigError(f"{where.describe()}: {err}") from None
    return dataclasses.replace(labels, path=str(target.resolve()))


def _data_rows(resolved: StageSettings) -> int:
    """Rows of the task's data: the user's file, or the generated steps."""
    if resolved.dataset.path:
        from opal_pipeline.data.loading import load_any

        return len(load_any(Path(resolved.dataset.path)))
    return int(resolved.dataset.steps)


def _task_settings(ref: str | dict[str, Any], preset: dict[str, Any], base: dict[str, Any], own: dict[str, Any] | None,
                   algorithms: tuple[str, ...], path: Path, task_where: Where,
                   where: Where) -> tuple[StageSettings, bool]:
    """One task's resolved sections, its data file and env checked; and whether it has a ground
    truth (a gt_rewards column, a generator's score or a supervisor). Precedence, lowest first:
    the task's defaults, the protocol's `preset`, the workflow's sections `base`, its overrides."""
    from opal_pipeline.data.tasks import get_task
    from opal_pipeline.rl.registry import ALGORITHMS, make_config

    spec = get_task(ref)
    task = spec.name
    task_sections = _sections(own or {}, where.child("overrides").child(task))
    merged = _deep_merge(_deep_merge(_deep_merge(spec.defaults, preset), base), task_sections)
    resolved = build(StageSettings, merged, task_where)
    if resolved.reward.dropout_dead_head == "redraw" and resolved.reward.dropout_output != "relu":
        # checked on the resolved sections: the protocol preset may be what sets the relu head
        raise ConfigError(f"{task_where.child('reward').child('dropout_dead_head').describe()}: redraw applies to a "
                          f"relu head; {task}'s reward.dropout_output is {resolved.reward.dropout_output!r} "
                          f"(expected relu, or dropout_dead_head: keep)")
    for algorithm in algorithms:
        try:
            make_config(algorithm, resolved.rl.params.get(algorithm) or {})
        except (ValueError, TypeError) as err:
            raise ConfigError(f"{where.child('rl').child('params').child(algorithm).describe()}: {err}") from None
    for name in resolved.rl.params:
        if name not in ALGORITHMS:
            raise unknown_key_error(name, sorted(ALGORITHMS), where.child("rl").child("params"))
    if spec.needs_data and not resolved.dataset.path:
        raise ConfigError(f"{where.child('tasks').describe()}: task '{task}' cannot be generated here "
                          f"(needs data): set dataset.path (or overrides.{task}.dataset.path) to its "
                          f"Parquet/Minari/D4RL file")
    data = None
    if resolved.dataset.path:
        data = _check_dataset_file(resolved.dataset.path, where.child("dataset").child("path"))
        _check_env(ref, data, where.child("tasks").child(task).child("env"))
    if resolved.dataset.supervisor:
        resolved = dataclasses.replace(resolved, dataset=dataclasses.replace(
            resolved.dataset, supervisor=_resolve_supervisor(resolved.dataset.supervisor, _dims(ref, data), path,
                                                             where.child("dataset").child("supervisor"))))
    truth = bool(resolved.dataset.supervisor) or data is None or data.has_truth or spec.gt_score is not None
    return resolved, truth
