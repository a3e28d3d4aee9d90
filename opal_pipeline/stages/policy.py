"""Stage `policy`: one offline RL seed on one reward variant.

The reward is the relabel stage's learned reward, or a baseline variant computed here:
`gt` (the dataset's ground truth), `zero`, `avg` (a constant: the dataset's mean reward).
Writes policy.safetensors + policy.json (how to rebuild it) and the training series.
`rl.normalize_reward` and `rl.replay_buffer` shape what RL sees (`training_data`). Policy
nodes that differ only in reward and seed may train together (stages/policy_group.py); each
writes the same files through `write_policy` under its own key.

A policy trained alone (not in a group) checkpoints its training every `checkpoint_every`
updates and at its end into ``<store>/checkpoints/policy/<training key>/`` (rl/checkpoints.py).
The training key is the policy's key without `updates`: a rerun after a failed or killed
attempt goes on from the last checkpoint, and a run of more updates goes on from a shorter
run's end, both to the result the uninterrupted run gives.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from opal_pipeline.data.schema import TransitionDataset, read_parquet
from opal_pipeline.rl.checkpoints import CheckpointFolder
from opal_pipeline.rl.device import to_device
from opal_pipeline.rl.registry import make_algorithm, total_updates
from opal_pipeline.rl.replay import last_transitions
from opal_pipeline.rl.trainer import minibatch_seed, train
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput, UpdateMeter
from opal_pipeline.stages.dataset import DATASET_FILE
from opal_pipeline.stages.params import StageParams, not_keyed
from opal_pipeline.stages.relabel import REWARDS_FILE, read_rewards
from opal_pipeline.store.keys import stage_key

POLICY_FILE = "policy.safetensors"
POLICY_SPEC_FILE = "policy.json"


@dataclass(frozen=True)
class PolicyParams(StageParams):
    """One offline RL run: the algorithm and its settings (`algorithm_params`, the workflow's
    `rl.params.<algorithm>`), `updates` as `rl.updates` counts them, the minibatch size, what
    RL sees of the reward (`normalize_reward`, `replay_buffer`), which reward (`reward_source`:
    learned, gt, zero or avg) and the experiment seed. `log_every` only paces the training
    series and `checkpoint_every` the training checkpoints (also written at the end; None: none),
    so neither is keyed: a new interval reuses the trained policy."""

    algorithm: str
    algorithm_params: dict[str, Any]
    updates: int
    batch_size: int
    normalize_reward: bool | str
    replay_buffer: int | None
    reward_source: str
    seed: int
    log_every: int = not_keyed(1000)
    checkpoint_every: int | None = not_keyed(10_000)


def reward_variant(source: str, data: TransitionDataset, learned: np.ndarray | None) -> np.ndarray:
    """(N,) float32 rewards for `source`: learned, gt, zero or avg."""
    if source == "learned":
        assert learned is not None
        return learned
    if source == "gt":
        return data.gt_rewards
    if source == "zero":
        return np.zeros(len(data), dtype=np.float32)
    if source == "avg":
        return np.full(len(data), data.gt_rewards.mean(), dtype=np.float32)
    raise ValueError(f"unknown reward source '{source}'; expected learned, gt, zero or avg")


def normalize_rewards(rewards: np.ndarray, mode: bool | str, terminals: np.ndarray) -> np.ndarray:
    """(N,) rewards as RL sees them. mode true: z-score; false: as given; "auto": z-score when
    no transition is terminal, else divide by the std without shifting; "nonnegative": shift
    so the smallest reward is 0, then divide by the std. A shift is harmless only without
    terminals: with them it changes what ending an episode is worth (a constant c per step
    adds c/(1-gamma) to surviving), so it can flip the incentive to survive; a positive scale
    never does. Bradley-Terry leaves a learned reward's offset free, so "nonnegative" anchors
    it: every step is worth at least nothing, surviving never costs (as the authors' ReLU
    dropout head, whose rewards are never negative). Constant rewards (zero, avg) are returned
    unchanged."""
    if mode is False:
        return rewards
    std = float(rewards.std())
    if std < 1e-8:
        return rewards
    if mode == "nonnegative":
        return ((rewards - rewards.min()) / std).astype(np.float32)
    if mode == "auto" and terminals.any():
        return (rewards / std).astype(np.float32)
    return ((rewards - rewards.mean()) / std).astype(np.float32)


def training_data(p: PolicyParams, data: TransitionDataset,
                  learned: np.ndarray | None) -> tuple[TransitionDataset, np.ndarray]:
    """The transitions a policy trains on (the last `replay_buffer` of them, or all) and
    their (N,) float32 rewards: the reward variant, normalised over those transitions."""
    rewards = reward_variant(p.reward_source, data, learned)
    if len(rewards) != len(data):
        raise ValueError(f"rewards have {len(rewards)} rows; the dataset has {len(data)}")
    if p.replay_buffer:
        data = last_transitions(data, p.replay_buffer)
        rewards = rewards[len(rewards) - len(data):]
    return data, normalize_rewards(rewards, p.normalize_reward, data.terminals)


def read_learned(ctx_inputs: dict[str, Any]) -> np.ndarray | None:
    """The relabel stage's rewards when the cell has them (learned rewards), else None."""
    return read_rewards(ctx_inputs["rewards"].file(REWARDS_FILE)) if "rewards" in ctx_inputs else None


def algorithm_params(p: PolicyParams) -> dict[str, Any]:
    """The algorithm's settings; a learning-rate schedule spans the run's updates unless set."""
    from opal_pipeline.rl.registry import ALGORITHMS

    params = dict(p.algorithm_params)
    config_class, _ = ALGORITHMS[p.algorithm]
    if "schedule_steps" in config_class.__dataclass_fields__ and "schedule_steps" not in params:
        params["schedule_steps"] = trainer_updates(p)
    return params


def trainer_updates(p: PolicyParams) -> int:
    """Gradient updates the trainer runs for `rl.updates` (AWR's paper schedule counts iterations
    of critic_steps + actor_steps updates; every other algorithm counts updates)."""
    return total_updates(p.algorithm, p.algorithm_params, p.updates)


def load_policy(folder: Path, device: str = "cpu") -> Any:
    """The trained algorithm of a policy artifact, ready to `act` (on `device` if it can)."""
    spec = json.loads((folder / POLICY_SPEC_FILE).read_text())
    algo = make_algorithm(spec["algorithm"], spec["obs_dim"], spec["act_dim"], spec["params"], spec["seed"])
    algo.load_state_dict(load_file(folder / POLICY_FILE))
    to_device(algo, device)
    return algo


def write_policy(out: Path, p: PolicyParams, data: TransitionDataset, seed: int,
                 state: dict[str, torch.Tensor], history: list[dict[str, float]]) -> StageOutput:
    """Write one policy artifact's files into `out`; returns its metrics and training series."""
    save_file({k: v.contiguous().cpu() for k, v in state.items()}, out / POLICY_FILE)
    (out / POLICY_SPEC_FILE).write_text(json.dumps({
        "algorithm": p.algorithm, "obs_dim": data.obs_dim, "act_dim": data.act_dim,
        "params": algorithm_params(p), "seed": seed}, sort_keys=True))
    series: dict[str, list[tuple[int, float]]] = {}
    for row in history:
        for name, value in row.items():
            if name != "step":
                series.setdefault(f"train/{name}", []).append((int(row["step"]), float(value)))
    return StageOutput(metrics={f"{k}_final": v[-1][1] for k, v in series.items()}, series=series)


def training_key(p: PolicyParams, input_keys: dict[str, str]) -> str:
    """The key of a policy's training whatever its length: the policy's keyed params but
    `updates`, with the algorithm's settings as resolved (a schedule spanning the run's updates
    is one of them, so runs with different schedules never share) and the logging interval
    (checkpoints carry the metric series); `input_keys`: role -> upstream artifact key."""
    fields = {name: value for name, value in p.key_fields().items() if name != "updates"}
    fields.update(algorithm_params=algorithm_params(p), log_every=p.log_every)
    return stage_key("policy-training", STAGE.version, fields, input_keys)


def checkpoint_folder(checkpoint_root: Path | None, p: PolicyParams,
                      input_keys: dict[str, str]) -> CheckpointFolder | None:
    """The training checkpoints of policy `p` under the store's `checkpoint_root` (None without a
    store or with checkpoints off); `input_keys`: role -> upstream artifact key."""
    if checkpoint_root is None or p.checkpoint_every is None:
        return None
    return CheckpointFolder(Path(checkpoint_root) / "policy" / training_key(p, input_keys), p.checkpoint_every)


def resumable_update(checkpoint_root: Path, p: PolicyParams, input_keys: dict[str, str]) -> int | None:
    """The update a run of `p` would go on from (its newest checkpoint within the run), or None."""
    folder = checkpoint_folder(checkpoint_root, p, input_keys)
    steps = [step for step, _ in folder.steps() if step <= trainer_updates(p)] if folder else []
    return steps[-1] if steps else None


def run(ctx: StageContext) -> StageOutput:
    p: PolicyParams = ctx.params
    full = read_parquet(ctx.inputs["dataset"].file(DATASET_FILE))
    data, rewards = training_data(p, full, read_learned(ctx.inputs))
    algo = make_algorithm(p.algorithm, data.obs_dim, data.act_dim, algorithm_params(p), ctx.seed)
    n_updates = trainer_updates(p)
    checkpoints = checkpoint_folder(ctx.checkpoint_root, p, {role: a.key for role, a in ctx.inputs.items()})
    resume = checkpoints.latest(at_most=n_updates) if checkpoints is not None else None
    if resume is not None:
        algo.load_state_dict(resume.algorithm)  # on the CPU, before the move
    device = to_device(algo, ctx.device)  # built on the CPU first: same initial weights everywhere
    meter = UpdateMeter(ctx, n_updates, p.log_every, start=resume.step if resume else 0,
                        sums=resume.window_sums if resume else None,
                        window=max(resume.window_counts.values(), default=0) if resume else 0)
    history = train(meter.wrap(algo), data, rewards, n_updates=n_updates, batch_size=p.batch_size,
                    seed=minibatch_seed(ctx.seed), log_every=p.log_every, device=device,
                    checkpoints=checkpoints, resume=resume)
    meter.unwrap(algo)
    output = write_policy(ctx.out, p, data, ctx.seed, algo.state_dict(), history)
    if resume is not None:
        output.record["resumed_from_update"] = resume.step
    return output


# Version 2: rl.normalize_reward "auto" (the default) divides by the std only where the data
# has terminals, rl.replay_buffer trains on the last N transitions, and AWR and BC save their
# networks as actor.* / critic.* (one RL base).
STAGE = StageDef("policy", 2, run, PolicyParams, memory_mb=1024, gpu=True)
