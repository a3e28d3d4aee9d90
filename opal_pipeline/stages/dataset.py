"""Stage `dataset`: generate a task's data (or validate a user's file) as dataset.parquet."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from opal_pipeline.data.schema import read_parquet, write_parquet
from opal_pipeline.data.tasks import get_task
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput

DATASET_FILE = "dataset.parquet"


def run(ctx: StageContext) -> StageOutput:
    p = ctx.params
    start = time.perf_counter()
    if p.get("path"):
        data = read_parquet(Path(p["path"]))
    else:
        data = get_task(p["task"]).generate(p["steps"], p["seed"], p["action_noise"])
    elapsed = time.perf_counter() - start
    write_parquet(data, ctx.out / DATASET_FILE)
    return StageOutput(metrics={
        "dataset/transitions": len(data),
        "dataset/episodes": int(len(np.unique(data.episode_ids))),
        "dataset/gt_reward_mean": float(data.gt_rewards.mean()),
        "dataset/transitions_per_s": len(data) / max(elapsed, 1e-9),
    })


STAGE = StageDef("dataset", 1, run)
