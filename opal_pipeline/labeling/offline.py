"""Queries a person can answer before the sweep asks them (`opal-pipe label --offline`).

The active loop's first batch is drawn from the pool with the reward stage's own generator
(``np.random.default_rng(seed).choice(P, initial_pairs, replace=False)``, the first draw of
`run_active_learning`), so it is known in advance: answered offline, it is replayed when the
sweep reaches the reward stage, which then asks only its active rounds.  Further pool pairs
(`extra`) are ordinary saved answers: replayed if the loop happens to pick them.
"""

from __future__ import annotations

import numpy as np

from opal_pipeline.data.snippets import QueryPool
from opal_pipeline.preference.labelers import Query

OFFLINE_ROUND = -1
"""The round recorded for extra pairs answered offline (not yet asked by any round)."""


def initial_queries(pool: QueryPool, initial_pairs: int, seed: int) -> list[Query]:
    """The pairs `run_active_learning(..., seed)` labels first, in its order."""
    rng = np.random.default_rng(seed)
    first = rng.choice(len(pool.left), size=min(initial_pairs, len(pool.left)), replace=False)
    return [_query(pool, int(p), 0) for p in first]


def extra_queries(pool: QueryPool, exclude: list[Query], count: int) -> list[Query]:
    """Up to `count` further pool pairs (pool order, itself random), none of `exclude`."""
    taken = {q.pair_id for q in exclude}
    ids = [p for p in range(len(pool.left)) if p not in taken][: max(0, count)]
    return [_query(pool, p, OFFLINE_ROUND) for p in ids]


def _query(pool: QueryPool, pair: int, round_index: int) -> Query:
    return Query(pair, int(pool.snippet_starts[pool.left[pair]]), int(pool.snippet_starts[pool.right[pair]]),
                 pool.length, round_index)
