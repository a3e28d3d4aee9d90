"""Stage `dataset`: a task's view of its recipe's transitions, with its ground truth.

`gt_rewards` becomes the task's own score (or the workflow's `dataset.supervisor`); the
reward learner never reads it, only the oracle, the baselines and the metrics do.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from opal_pipeline.data.schema import read_parquet, write_parquet
from opal_pipeline.data.supervisors import load_supervisor
from opal_pipeline.data.tasks import get_task
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput, write_left_out
from opal_pipeline.stages.params import StageParams, keyed_when_set
from opal_pipeline.stages.transitions import TRANSITIONS_FILE

DATASET_FILE = "dataset.parquet"
NO_TRUTH = "the data has no ground-truth reward (no gt_rewards column, no dataset.supervisor)"


@dataclass(frozen=True)
class DatasetParams(StageParams):
    """`task`: a task name, or an inline task's entry (a mapping); `supervisor`: the
    workflow's module:function ground truth (None: the task's own), keyed with its file's digest."""

    task: Any
    supervisor: str | None = None
    supervisor_sha256: str | None = keyed_when_set()


def run(ctx: StageContext) -> StageOutput:
    p: DatasetParams = ctx.params
    data = read_parquet(ctx.inputs["transitions"].file(TRANSITIONS_FILE))
    if p.supervisor:
        supervisor = load_supervisor(p.supervisor, Path.cwd(), data.obs_dim, data.act_dim)
        scores = supervisor.score(data.observations, data.actions, data.next_observations)
        data = replace(data, gt_rewards=scores.astype(np.float32))
    else:
        data = get_task(p.task).relabel(data)
    write_parquet(data, ctx.out / DATASET_FILE)
    if not data.has_truth:
        write_left_out(ctx.out, {name: NO_TRUTH for name in ("dataset/gt_reward_mean", "dataset/gt_reward_std")})
        return StageOutput()
    return StageOutput(metrics={"dataset/gt_reward_mean": float(data.gt_rewards.mean()),
                                "dataset/gt_reward_std": float(data.gt_rewards.std())})


STAGE = StageDef("dataset", 2, run, DatasetParams)
