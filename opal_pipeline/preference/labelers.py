"""Who answers a query: the synthetic oracle here; a person in `labeling/`.

A labeler takes queries and returns, per query, P(right preferred): 1.0, 0.0, 0.5 for
equal, or None when skipped. The same interface serves the oracle, a person, and a Ray
actor proxy, so every query method works with each.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np


@dataclass(frozen=True)
class Query:
    """One snippet pair: two start rows in the dataset and a shared snippet length."""

    pair_id: int
    left_start: int
    right_start: int
    length: int
    round: int


class Labeler(Protocol):
    def label(self, queries: Sequence[Query]) -> list[float | None]:
        """Per query P(right preferred) in {0, 0.5, 1}, or None when skipped."""


def snippet_sums(values: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """(K,) sums of values[start:start+length] for each start, via a prefix sum (float64)."""
    prefix = np.concatenate(([0.0], np.cumsum(values, dtype=np.float64)))
    starts = np.asarray(starts, dtype=np.int64)
    return prefix[starts + length] - prefix[starts]


class OracleLabeler:
    """Prefers the snippet with the higher ground-truth return (the paper's synthetic labels).

    `scores` (N,) is a per-transition score: the dataset's ground-truth reward, or a
    user-defined supervisor's score of each transition.
    """

    def __init__(self, scores: np.ndarray):
        self.scores = np.asarray(scores, dtype=np.float64)

    def label(self, queries: Sequence[Query]) -> list[float | None]:
        if not queries:
            return []
        length = queries[0].length
        left = snippet_sums(self.scores, np.array([q.left_start for q in queries]), length)
        right = snippet_sums(self.scores, np.array([q.right_start for q in queries]), length)
        return [float(v) for v in np.where(right > left, 1.0, np.where(right < left, 0.0, 0.5))]
