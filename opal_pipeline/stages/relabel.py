"""Stage `relabel`: the learned reward (model point estimate) of every transition."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from opal_pipeline.data.schema import read_parquet
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput, write_left_out
from opal_pipeline.stages.params import StageParams
from opal_pipeline.stages.dataset import DATASET_FILE, NO_TRUTH
from opal_pipeline.stages.reward import load_reward_model, reward_states

REWARDS_FILE = "rewards.parquet"


def read_rewards(path) -> np.ndarray:
    """(N,) float32 rewards of a relabel artifact's file."""
    return pq.read_table(path).column("reward").to_numpy().astype(np.float32)


def is_constant(mean: float, std: float) -> bool:
    """Whether rewards with this mean and std are one value: a constant's float32 std is
    rounding of its mean, not spread (a dead ReLU dropout head gives 0 everywhere)."""
    return std <= 1e-6 * max(1.0, abs(mean))


@dataclass(frozen=True)
class RelabelParams(StageParams):
    """`round`: the active-learning round whose model relabels (None: the last)."""

    round: int | None = None


def run(ctx: StageContext) -> StageOutput:
    data = read_parquet(ctx.inputs["dataset"].file(DATASET_FILE))
    model = load_reward_model(ctx.inputs["reward"].path, ctx.params.round)
    rewards = model.mean_reward(reward_states(data)).numpy().astype(np.float32)
    pq.write_table(pa.table({"reward": rewards}), ctx.out / REWARDS_FILE)
    metrics = {"relabel/reward_mean": float(rewards.mean()), "relabel/reward_std": float(rewards.std())}
    if not data.has_truth:
        write_left_out(ctx.out, {"relabel/gt_correlation": NO_TRUTH})
        return StageOutput(metrics=metrics)
    gt = data.gt_rewards.astype(np.float64)
    corr = float(np.corrcoef(rewards, gt)[0, 1]) if rewards.std() > 0 and gt.std() > 0 else 0.0
    return StageOutput(metrics={**metrics, "relabel/gt_correlation": corr})


STAGE = StageDef("relabel", 2, run, RelabelParams)
