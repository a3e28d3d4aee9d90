"""Stage `query_pool`: candidate snippet pairs and held-out pairs, drawn from the dataset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opal_pipeline.data.schema import read_parquet
from opal_pipeline.data.snippets import build_query_pool
from opal_pipeline.config.schema import QueryConfig
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput
from opal_pipeline.stages.params import StageParams
from opal_pipeline.stages.dataset import DATASET_FILE


@dataclass(frozen=True, kw_only=True)
class QueryPoolParams(QueryConfig, StageParams):
    """The workflow's `queries` section and the experiment seed that draws the pool."""

    seed: int


def run(ctx: StageContext) -> StageOutput:
    p: QueryPoolParams = ctx.params
    data = read_parquet(ctx.inputs["dataset"].file(DATASET_FILE))
    pool = build_query_pool(data.episode_ids, p.snippet_length, p.pool_snippets, p.pool_pairs,
                            p.heldout_pairs, np.random.default_rng(ctx.seed),
                            fraction=p.pool_fraction, layout=p.pool_layout)
    pool.write(ctx.out)
    return StageOutput(metrics={"pool/snippets": len(pool.snippet_starts), "pool/pairs": len(pool.left),
                                "pool/heldout_pairs": len(pool.heldout_left_starts),
                                "pool/last_row": int(pool.snippet_starts.max()) + pool.length})


STAGE = StageDef("query_pool", 1, run, QueryPoolParams)
