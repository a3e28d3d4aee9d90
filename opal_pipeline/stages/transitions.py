"""Stage `transitions`: a data recipe's transitions, generated once for every task sharing it.

Tasks with the same data recipe (the five open-maze behaviours, say) differ only in their
ground truth, which the `dataset` stage writes; so the costly generation runs once. A
user's file (Parquet, Minari folder, D4RL HDF5) is validated and converted here instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opal_pipeline.data.schema import write_parquet
from opal_pipeline.data.tasks import TASKS
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput
from opal_pipeline.stages.params import StageParams, keyed_when_set

TRANSITIONS_FILE = "transitions.parquet"


def generator_task(recipe: str):
    """The first registered task with `recipe` (all of them generate the same transitions)."""
    return next(t for t in TASKS.values() if (t.data_recipe or t.name) == recipe)


@dataclass(frozen=True)
class TransitionsParams(StageParams):
    """A data recipe's generation (recipe, steps, seed, action_noise), or a user's file
    (path, sha256: keyed by its content)."""

    recipe: str | None = keyed_when_set()
    steps: int | None = keyed_when_set()
    seed: int | None = keyed_when_set()
    action_noise: float | None = keyed_when_set()
    path: str | None = keyed_when_set()
    sha256: str | None = keyed_when_set()


def run(ctx: StageContext) -> StageOutput:
    p: TransitionsParams = ctx.params
    if p.path:
        from opal_pipeline.data.loading import load_any

        data = load_any(Path(p.path))
    else:
        data = generator_task(p.recipe).generate(p.steps, p.seed, p.action_noise)
    write_parquet(data, ctx.out / TRANSITIONS_FILE)
    return StageOutput(metrics={"dataset/transitions": len(data),
                                "dataset/episodes": int(len(np.unique(data.episode_ids)))})


STAGE = StageDef("transitions", 1, run, TransitionsParams)
