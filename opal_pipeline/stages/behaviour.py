"""Stage `behaviour`: an online SAC run whose checkpoints are the D4RL behaviour levels.

Params (all hashed): ``env`` (a data/d4rl_recipes.BEHAVIOUR_ENVS name), ``seed``, ``sac`` (SAC
config overrides) and ``online`` (rl/online.OnlineConfig overrides). The run checkpoints into
a folder that outlives a killed attempt (``checkpoint_folder``: ``<store>/checkpoints/
behaviour/<key>``), so a rerun of the same key resumes from the last checkpoint instead of
step 0; once total_steps are done the stage publishes:

* ``progress.json``: the evaluation history (step, wall seconds, returns, policy file);
* ``levels.json``: the chosen levels (d4rl_recipes.select_levels: each candidate checkpoint
  measured with SELECTION_EPISODES sampled-action episodes) with the expert return used;
* ``policy-medium.safetensors`` / ``policy-expert.safetensors``: the acting parts;
* ``medium-replay.parquet``: the replay buffer up to the medium checkpoint.

Resumed runs are bit-identical to uninterrupted ones only with the same torch thread count on
the same CPU (the stage runs single-threaded unless the DAG grants more).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass

import numpy as np
from pathlib import Path
from typing import Any

from opal_pipeline.data.d4rl_recipes import (
    EXPERT_WINDOW,
    MEDIUM_BAND,
    SELECTION_EPISODES,
    Level,
    LevelChoice,
    get_behaviour_env,
    replay_dataset,
    select_levels,
)
from opal_pipeline.data.schema import write_parquet
from opal_pipeline.rl.base import config_from_dict
from opal_pipeline.rl.online import PROGRESS_FILE, OnlineConfig, OnlineRun, Progress, read_buffer
from opal_pipeline.rl.sac import SAC, SACConfig
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput
from opal_pipeline.stages.params import StageParams
from opal_pipeline.store.keys import stage_key

VERSION = 2
"""2: levels chosen by sampled-action returns, the expert as the best of the last checkpoints
(1: by the run's deterministic evaluations, the expert its last one)."""
TRAINING_VERSION = 1
"""The version of the SAC run itself, which names its checkpoint folder: choosing levels
differently (VERSION) reuses a run already trained."""
CHECK_EPISODES = 10
"""Episodes the shipped-weights test rolls out; its recorded band is the export's mean return
+- 3 standard errors of a CHECK_EPISODES-episode mean."""
SELECTION_RULE = (f"each candidate checkpoint measured by {SELECTION_EPISODES} sampled-action episodes; "
                  f"expert: the best of the last {EXPERT_WINDOW} checkpoints of a finished run; medium: the "
                  f"first checkpoint within {100 * MEDIUM_BAND[0]:.0f}-{100 * MEDIUM_BAND[1]:.0f}% of the expert return "
                  f"(stage behaviour v{VERSION})")
"""What provenance.json records as the rule the levels were chosen by."""
LEVELS_FILE = "levels.json"
PROVENANCE_FILE = "provenance.json"
REPLAY_FILE = "medium-replay.parquet"


@dataclass(frozen=True)
class BehaviourParams(StageParams):
    """A SAC behaviour run of a D4RL environment: `sac` and `online` override SACConfig and
    OnlineConfig fields (rl/sac.py, rl/online.py), validated by `behaviour_params`."""

    env: str
    seed: int
    sac: dict[str, Any]
    online: dict[str, Any]


def behaviour_params(env: str, seed: int = 0, sac: dict[str, Any] | None = None,
                     online: dict[str, Any] | None = None) -> BehaviourParams:
    """The stage's params, validated (unknown config keys raise ValueError naming them)."""
    get_behaviour_env(env)
    config_from_dict(SACConfig, dict(sac or {}), owner="behaviour.sac")
    config_from_dict(OnlineConfig, dict(online or {}), owner="behaviour.online")
    return BehaviourParams(env, int(seed), dict(sac or {}), dict(online or {}))


def behaviour_key(params: BehaviourParams) -> str:
    """The key of the stage's published level folder."""
    return stage_key("behaviour", VERSION, params.key_fields(), {})


def training_key(params: BehaviourParams) -> str:
    """The key of the SAC run of `params` (its checkpoint folder's name)."""
    return stage_key("behaviour", TRAINING_VERSION, params.key_fields(), {})


def checkpoint_folder(store_root: Path, params: BehaviourParams) -> Path:
    """Where a run of `params` keeps its checkpoints between attempts."""
    return Path(store_root) / "checkpoints" / "behaviour" / training_key(params)


def make_run(params: BehaviourParams, folder: Path, log=lambda message: None) -> OnlineRun:
    """The (possibly resumed) online run of `params` checkpointing into `folder`."""
    spec = get_behaviour_env(params.env)
    sac_config = config_from_dict(SACConfig, params.sac, owner="behaviour.sac")
    online = config_from_dict(OnlineConfig, params.online, owner="behaviour.online")
    agent = SAC(spec.obs_dim, spec.act_dim, sac_config, seed=params.seed)
    return OnlineRun(lambda: spec.make_env(), agent, online, params.seed, folder, log)


def choose_levels(progress: Progress, params: BehaviourParams, folder: Path, finished: bool,
                  wanted: tuple[str, ...] = ("medium", "expert")) -> LevelChoice:
    """The `wanted` levels of the run in `folder` (d4rl_recipes.select_levels), each candidate
    measured by `sampled_returns` over SELECTION_EPISODES; unfinished runs cut the medium band
    from the published expert return."""
    spec = get_behaviour_env(params.env)
    evaluations = [(e.step, e.mean, e.policy_file) for e in progress.evaluations]

    def measure(policy_file: str) -> np.ndarray:
        return sampled_returns(params.env, folder / policy_file, SELECTION_EPISODES).returns

    return select_levels(evaluations, measure, spec.published_expert, finished, spec.published_source,
                         wanted=wanted)


def _store_root(ctx: StageContext) -> Path:
    """The store root: ctx.out is ``<root>/tmp/<key>.<suffix>`` (store/artifact_store.py)."""
    return ctx.out.parent.parent


def run(ctx: StageContext) -> StageOutput:
    p = ctx.params
    folder = checkpoint_folder(_store_root(ctx), p)
    progress = make_run(p, folder, lambda message: ctx.progress(0, 0, "", message)).run()  # notes only
    choice = choose_levels(progress, p, folder, finished=True)
    write_level_folder(folder, choice, ctx.out)
    metrics = {f"behaviour/{name}_return": level.mean_return for name, level in choice.levels.items()}
    metrics.update({f"behaviour/{name}_step": float(level.step) for name, level in choice.levels.items()})
    metrics["behaviour/wall_s"] = progress.wall_s
    series = {"behaviour/eval_return": [(e.step, e.mean) for e in progress.evaluations]}
    return StageOutput(metrics=metrics, series=series)


def write_level_folder(folder: Path, choice: LevelChoice, out: Path) -> None:
    """From checkpoint `folder` into `out`: progress.json, levels.json (the levels, the expert
    return and its source, every measured checkpoint's sampled mean), the level policies and
    the medium-replay buffer (data/behaviour_library.py reads this layout)."""
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(folder / PROGRESS_FILE, out / PROGRESS_FILE)
    for name, level in choice.levels.items():
        shutil.copyfile(folder / level.policy_file, out / f"policy-{name}.safetensors")
    if "medium" in choice.levels:
        write_parquet(replay_dataset(read_buffer(folder, choice.levels["medium"].step)), out / REPLAY_FILE)
    measured = measured_summary(choice)
    (out / LEVELS_FILE).write_text(json.dumps(
        {"expert_return": choice.expert_return, "expert_source": choice.expert_source,
         "levels": {k: vars(v) for k, v in choice.levels.items()}, "measured": measured},
        indent=1, sort_keys=True))


def measured_summary(choice: LevelChoice) -> dict[str, dict[str, float]]:
    """{step: {mean, std, episodes}} of every checkpoint measured while choosing `choice`."""
    return {str(step): {"mean": float(r.mean()), "std": float(r.std()), "episodes": len(r)}
            for step, r in sorted(choice.measured.items())}


STAGE = StageDef("behaviour", VERSION, run, BehaviourParams, memory_mb=2048)


# ---------------------------------------------------------------- shipping a run's levels

def export_levels(store_root: Path, params: BehaviourParams, out: Path, train_command: str,
                  machine: str) -> dict[str, Any]:
    """Write the level folder of the (possibly unfinished) run of `params` into `out`, plus
    provenance.json: the command, the `machine` it trained on (CPU model, threads, load),
    training wall time and step rate, the selection rule, and per shipped level its checkpoint
    step, the mean and spread of the SELECTION_EPISODES sampled-action episodes it was chosen
    by (what its data look like) and the recorded band. Unfinished runs ship medium only
    (expert = published)."""
    folder, progress, finished = _trained_run(store_root, params)
    choice = choose_levels(progress, params, folder, finished)
    write_level_folder(folder, choice, Path(out))
    provenance = {**_run_record(params, progress, finished, train_command, machine),
                  "expert_return_used": choice.expert_return, "expert_source": choice.expert_source,
                  "levels": {name: _shipped_level(name, level, choice) for name, level in choice.levels.items()}}
    (Path(out) / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=1, sort_keys=True))
    return provenance


def add_levels(store_root: Path, params: BehaviourParams, out: Path, names: tuple[str, ...], train_command: str,
               machine: str) -> dict[str, Any]:
    """Add the levels `names` (only "expert") of the run of `params` to the shipped level
    folder `out`, keeping what it holds: its other levels, its medium-replay buffer and the
    expert return its medium band was cut from. For a folder whose medium came from an earlier run of the same config
    (on another CPU, so other weights) and whose datasets have committed results.

    Each added level's provenance entry carries its own ``run`` (the record export_levels
    writes at the top: command, machine, wall time, steps, stage key, rule) and the sampled
    means of the candidates it was chosen from; its policy's training curve goes to
    ``progress-<level>.json``. Raises ValueError before writing anything if `out` has no
    level folder, already holds a level of `names`, or the run has not reached one."""
    if set(names) - {"expert"}:
        raise ValueError(f"cannot add level(s) {sorted(set(names) - {'expert'})}: only 'expert' can be added "
                         "(a medium's band is cut from its own run's expert return)")
    out = Path(out)
    levels_path, provenance_path = out / LEVELS_FILE, out / PROVENANCE_FILE
    if not levels_path.is_file() or not provenance_path.is_file():
        raise ValueError(f"{out}: no {LEVELS_FILE} and {PROVENANCE_FILE} to add to; export a run first")
    levels_file = json.loads(levels_path.read_text())
    provenance = json.loads(provenance_path.read_text())
    already = sorted(set(names) & set(levels_file.get("levels", {})))
    if already:
        raise ValueError(f"{levels_path}: already holds {', '.join(already)}; expected only new levels")
    folder, progress, finished = _trained_run(store_root, params)
    choice = choose_levels(progress, params, folder, finished, wanted=names)
    absent = [name for name in names if name not in choice.levels]
    if absent:
        raise ValueError(f"{folder}: the run (step {progress.step:,}, finished: {finished}) has not reached "
                         f"{', '.join(absent)}; train it further (scripts/train_behaviour.py)")
    run = _run_record(params, progress, finished, train_command, machine)
    measured = measured_summary(choice)
    for name in names:
        level = choice.levels[name]
        shutil.copyfile(folder / level.policy_file, out / f"policy-{name}.safetensors")
        shutil.copyfile(folder / PROGRESS_FILE, out / f"progress-{name}.json")
        levels_file["levels"][name] = {**vars(level), "run": run["stage_key"]}
        provenance["levels"][name] = {**_shipped_level(name, level, choice),
                                      "run": {**run, "expert_source": choice.expert_source, "measured": measured}}
    levels_path.write_text(json.dumps(levels_file, indent=1, sort_keys=True))
    provenance_path.write_text(json.dumps(provenance, indent=1, sort_keys=True))
    return provenance


def _trained_run(store_root: Path, params: BehaviourParams) -> tuple[Path, Progress, bool]:
    """The checkpoint folder of the run of `params`, its progress and whether it finished."""
    folder = checkpoint_folder(store_root, params)
    progress = Progress.read(folder)
    if progress is None:
        raise ValueError(f"{folder}: no checkpoint yet; train first (scripts/train_behaviour.py)")
    finished = progress.step >= config_from_dict(OnlineConfig, params.online, "behaviour.online").total_steps
    return folder, progress, finished


def _run_record(params: BehaviourParams, progress: Progress, finished: bool, train_command: str,
                machine: str) -> dict[str, Any]:
    """What provenance.json says of the SAC run levels came from."""
    return {"env_id": get_behaviour_env(params.env).env_id, "stage_key": training_key(params),
            "params": params.key_fields(), "train_command": train_command, "training_wall_s": progress.wall_s,
            "steps": progress.step, "seconds_per_step": progress.wall_s / max(progress.step, 1),
            "finished": finished, "selection_rule": SELECTION_RULE, "cpu": machine}


def _shipped_level(name: str, level: Level, choice: LevelChoice) -> dict[str, Any]:
    """A shipped level's provenance entry: its checkpoint, the sampled-action returns it was
    chosen by, its medium band (None for expert) and the band the shipped-weights test checks."""
    returns = choice.measured[level.step]
    expert = choice.expert_return
    band = [MEDIUM_BAND[0] * expert, MEDIUM_BAND[1] * expert] if name == "medium" else None
    mean, std = float(returns.mean()), float(returns.std())
    margin = 3.0 * std / np.sqrt(CHECK_EPISODES)
    return {"step": level.step, "checkpoint_eval_return": level.deterministic_return,
            "eval_return": mean, "eval_return_std": std, "eval_episodes": len(returns), "band": band,
            "in_band": None if band is None else bool(band[0] <= mean <= band[1]),
            "check_band": [mean - margin, mean + margin], "check_episodes": CHECK_EPISODES}


def sampled_returns(env: str, policy_file: Path, episodes: int):
    """RolloutResult of `episodes` sampled-action episodes (what a level's data are made of) of
    the policy in `policy_file`: start states seeded 0, 1, ..., the policy's noise seeded 0."""
    from opal_pipeline.data.d4rl_recipes import BehaviourPolicy
    from opal_pipeline.evaluation.rollouts import rollout_returns

    spec = get_behaviour_env(env)
    policy = BehaviourPolicy.load(policy_file, spec.obs_dim, spec.act_dim, seed=0)
    return rollout_returns(lambda seed: spec.make_env(), policy.sample, episodes, 0, 1000)
