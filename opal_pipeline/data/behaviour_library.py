"""Trained behaviour levels on disk, and the D4RL-style datasets built from them.

A *level folder* has the layout the `behaviour` stage publishes (stages/behaviour.py):
``levels.json`` ({"expert_return": float, "levels": {name: {step, mean_return, policy_file}}}),
``policy-<level>.safetensors`` for each level reached, ``medium-replay.parquet`` once medium is
reached, and ``progress.json`` (the training curve). The repository ships one per env under
``opal_pipeline/data/behaviour_policies/<env>/`` with ``provenance.json`` (the exact command,
its wall time, the step rate measured here, the recorded return band of each shipped level).
A level added from another run (stages/behaviour.add_levels) names that run's key in its
``levels.json`` entry (``run``), carries the run's record in its provenance entry, and brings
that run's curve as ``progress-<level>.json``.

``build(task, level, steps, seed, folder)`` makes the dataset of one level:

* ``medium`` / ``expert``: ``steps`` transitions (D4RL: 1M) of sampled-action rollouts;
* ``medium-replay``: the replay buffer up to the medium checkpoint, as it is (its first
  ``steps`` rows if fewer are asked for);
* ``medium-expert``: ``steps // 2`` medium rows (cut at their last episode end) then expert rows,
  as stitch_dataset.py concatenates the two 1M files.

A level that is not in the folder raises ``BehaviourNotTrained`` saying how long training it
would take here and how to do it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from opal_pipeline.data.d4rl_recipes import (
    BEHAVIOUR_ENVS,
    BehaviourPolicy,
    get_behaviour_env,
    rollout,
    stitch,
)
from opal_pipeline.data.schema import DatasetError, TransitionDataset, read_parquet

SHIPPED = Path(__file__).parent / "behaviour_policies"
LEVELS_FILE = "levels.json"
PROVENANCE_FILE = "provenance.json"
REPLAY_FILE = "medium-replay.parquet"
DATASET_LEVELS = ("medium", "medium-replay", "medium-expert", "expert")
TOTAL_STEPS = 1_000_000
FALLBACK_SECONDS_PER_STEP = 0.010
"""Used only before any run was timed here: ~100 SAC updates/s single-threaded on this CPU
(measured at 2,000 updates in 20 s on an idle core, tests/rl smoke run)."""


class BehaviourNotTrained(DatasetError):
    """The behaviour level a dataset needs is neither shipped nor in the given folder."""


def shipped_folder(task: str) -> Path:
    return SHIPPED / task


def read_levels(folder: Path) -> dict[str, dict[str, Any]]:
    """{level: {step, mean_return, policy_file, ...}} of a level folder; {} when it has none."""
    return _levels_file(folder).get("levels", {})


def read_expert_return(folder: Path) -> float | None:
    """The expert return a level folder's medium band was cut from; None when it has no levels."""
    value = _levels_file(folder).get("expert_return")
    return None if value is None else float(value)


def _levels_file(folder: Path) -> dict[str, Any]:
    path = Path(folder) / LEVELS_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def read_provenance(folder: Path) -> dict[str, Any]:
    path = Path(folder) / PROVENANCE_FILE
    return json.loads(path.read_text()) if path.is_file() else {}


def needed_levels(level: str) -> tuple[str, ...]:
    """The trained levels a dataset level is made from."""
    return {"medium": ("medium",), "medium-replay": ("medium",), "expert": ("expert",),
            "medium-expert": ("medium", "expert")}[level]


def training_estimate(task: str) -> str:
    """How long training `task`'s SAC to 1M steps takes, from the step rate a shipped run measured
    (named with the CPU it ran on: the rate is that machine's, not necessarily this one's)."""
    provenances = {env: read_provenance(shipped_folder(env)) for env in BEHAVIOUR_ENVS}
    rates = {env: p["seconds_per_step"] for env, p in provenances.items() if "seconds_per_step" in p}

    def measured_on(env: str) -> str:
        cpu = str(provenances[env].get("cpu", "")).split(",")[0]
        return f" on {cpu}" if cpu else ""

    rate = rates.get(task)
    if rate is not None:
        basis = f"measured by the shipped {task} run{measured_on(task)}"
    elif rates:  # another env's run, the least loaded one (same network sizes)
        other = min(rates, key=rates.get)
        rate = rates[other]
        basis = (f"the rate of the shipped {get_behaviour_env(other).env_id} run{measured_on(other)} "
                 "(same network sizes)")
    else:
        rate, basis = FALLBACK_SECONDS_PER_STEP, "about 100 SAC updates/s on one core"
    hours = TOTAL_STEPS * rate / 3600.0
    reached = {env: info["step"] for env, p in provenances.items() if (info := p.get("levels", {}).get("medium"))}
    medium = ("medium came at step " + ", ".join(f"{step:,} ({env})" for env, step in reached.items())
              if reached else "medium usually comes within the first 10-20%")
    return (f"training SAC on {get_behaviour_env(task).env_id} for {TOTAL_STEPS:,} steps takes about "
            f"{hours:.1f} h of one core ({rate * 1000:.1f} s per 1,000 steps, {basis}); {medium} "
            "of the runs trained here")


def missing(task: str, level: str, folder: Path) -> list[str]:
    """The trained levels `level` needs that `folder` lacks."""
    have = read_levels(folder)
    return [name for name in needed_levels(level) if name not in have]


def check_trained(task: str, level: str, folder: Path | None = None) -> Path:
    """The level folder to build from (default: the shipped one); BehaviourNotTrained otherwise."""
    folder = Path(folder) if folder is not None else shipped_folder(task)
    lacking = missing(task, level, folder)
    if lacking:
        raise BehaviourNotTrained(
            f"{task}-{level}: its behaviour policy ({', '.join(lacking)}) is not trained yet "
            f"({folder} holds {', '.join(sorted(read_levels(folder))) or 'no level'}); "
            f"{training_estimate(task)}. Train it with "
            f"`opal-pipe datasets build {task}-{level} --train-behaviour` "
            f"(resumable: scripts/train_behaviour.py {task} --hours H continues a stopped run)")
    return folder


def policy(task: str, level: str, folder: Path, seed: int) -> BehaviourPolicy:
    """The trained `level` ('medium' or 'expert') policy of a level folder, sampling from `seed`."""
    spec = get_behaviour_env(task)
    return BehaviourPolicy.load(Path(folder) / f"policy-{level}.safetensors", spec.obs_dim, spec.act_dim, seed)


def level_rollout(task: str, level: str, steps: int, seed: int, folder: Path) -> TransitionDataset:
    """`steps` sampled-action transitions of the `level` policy (episode seeds from `seed`)."""
    from opal_pipeline.store.keys import derive_seed

    behaviour = policy(task, level, folder, derive_seed(seed, "actions", level))
    env = get_behaviour_env(task).make_env()
    try:
        return rollout(behaviour.sample, env, steps, seed)
    finally:
        env.close()


def build(task: str, level: str, steps: int, seed: int, folder: Path | None = None) -> TransitionDataset:
    """The `task`-`level` dataset (see the module docstring); BehaviourNotTrained if untrained."""
    if level not in DATASET_LEVELS:
        raise ValueError(f"unknown dataset level '{level}'; expected one of {DATASET_LEVELS}")
    if steps <= 0:
        raise ValueError(f"steps is {steps}; expected a positive number of transitions")
    folder = check_trained(task, level, folder)
    if level == "medium-replay":
        return first_rows(read_parquet(folder / REPLAY_FILE), steps)
    if level == "medium-expert":
        half = max(steps // 2, 1)
        return stitch(level_rollout(task, "medium", half, seed, folder),
                      level_rollout(task, "expert", steps - half, seed, folder), max_rows=steps)
    return level_rollout(task, level, steps, seed, folder)


def first_rows(data: TransitionDataset, steps: int) -> TransitionDataset:
    """`data` itself if it has at most `steps` rows, else its first `steps` (last row a timeout)."""
    if len(data) <= steps:
        return data
    cut = {name: getattr(data, name)[:steps].copy() for name in (
        "observations", "actions", "next_observations", "terminals", "timeouts", "episode_ids",
        "segment_ids", "gt_rewards")}
    if not (cut["terminals"][-1] or cut["timeouts"][-1]):
        cut["timeouts"][-1] = True
    return replace(data, **cut)


def content_tag(task: str, level: str) -> str:
    """A short hash of the shipped files `level` is built from ('untrained' when absent), so a
    retrained policy gives its datasets a new recipe (and a new store key)."""
    folder = shipped_folder(task)
    if missing(task, level, folder):
        return "untrained"
    digest = hashlib.sha256()
    for name in needed_levels(level):
        digest.update((folder / f"policy-{name}.safetensors").read_bytes())
    if level == "medium-replay":
        digest.update((folder / REPLAY_FILE).read_bytes())
    return digest.hexdigest()[:12]


def data_tags(tasks) -> dict[str, str]:
    """{task: content_tag} for the D4RL-level tasks among `tasks` (others are left out): what a
    results part records, so that a part made from levels since replaced can be told apart."""
    tags = {}
    for task in sorted(set(tasks)):
        found = dataset_level(task)
        if found is not None:
            tags[task] = content_tag(*found)
    return tags


def episode_return_summary(data: TransitionDataset) -> dict[str, float]:
    """Mean return of the complete episodes (ending in a terminal or a 1000-step timeout of an
    uncut episode), their count, and the mean over all episodes including a cut last one."""
    from opal_pipeline.data.d4rl_recipes import episode_returns

    returns = episode_returns(data)
    complete = returns[:-1] if not data.terminals[-1] and _cut_last(data) else returns
    return {"complete_mean": float(np.mean(complete)) if len(complete) else float("nan"),
            "complete_episodes": float(len(complete)), "all_mean": float(np.mean(returns))}


def _cut_last(data: TransitionDataset) -> bool:
    last = data.episode_ids == data.episode_ids[-1]
    return int(last.sum()) < 1000


REFERENCES_FILE = SHIPPED / "references.json"
"""{env: {"random": mean return}} measured with data/reference.measure_reference_scores
(20 episodes, seed 0) on the env's dataset tasks."""


def reference_scores(task: str) -> dict[str, float]:
    """D4RL-style reference returns: the random policy's and each shipped level's (both measured
    here), and the published SAC expert's (``expert_published``, data/d4rl_recipes.py)."""
    refs = json.loads(REFERENCES_FILE.read_text()).get(task, {}) if REFERENCES_FILE.is_file() else {}
    out = {name: float(value) for name, value in refs.items()}
    for name, info in read_provenance(shipped_folder(task)).get("levels", {}).items():
        out[name] = float(info["eval_return"])
    out["expert_published"] = get_behaviour_env(task).published_expert
    return out


def listed_size(name: str, default_steps: int) -> str | None:
    """A D4RL level's size as `datasets list` shows it: the rows it holds once its behaviour
    policy is shipped (medium-replay: the buffer as it is), else which levels are not trained
    yet; None for other tasks."""
    level = dataset_level(name)
    if level is None:
        return None
    folder = shipped_folder(level[0])
    lacking = missing(*level, folder)
    if lacking:
        return f"not trained ({', '.join(lacking)})"
    if level[1] == "medium-replay":
        return f"{replay_rows(folder):,} (buffer)"
    return f"{default_steps:,}"


def replay_rows(folder: Path) -> int:
    """Transitions in a level folder's medium-replay buffer (read from the Parquet footer)."""
    import pyarrow.parquet as pq

    return pq.read_metadata(Path(folder) / REPLAY_FILE).num_rows


def dataset_level(name: str) -> tuple[str, str] | None:
    """('hopper', 'medium-replay') for 'hopper-medium-replay'; None for other task names."""
    from opal_pipeline.data.d4rl_recipes import BEHAVIOUR_ENVS

    for level in sorted(DATASET_LEVELS, key=len, reverse=True):
        env = name[: -len(level) - 1]
        if name.endswith("-" + level) and env in BEHAVIOUR_ENVS:
            return env, level
    return None


def untrained(name: str) -> bool:
    """True for a D4RL-style dataset task whose shipped behaviour levels are missing (its
    generate raises BehaviourNotTrained); False for every other task."""
    level = dataset_level(name)
    return level is not None and bool(missing(level[0], level[1], shipped_folder(level[0])))
