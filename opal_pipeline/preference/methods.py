"""Names a workflow may use for how the reward is obtained.

A query method pairs a way to represent reward uncertainty (an ensemble of networks or
MC dropout in one network) with a way to value a query (random, disagreement, information
gain). A baseline reward variant skips reward learning altogether.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QueryMethod:
    name: str
    model: str  # "ensemble" | "dropout"
    acquisition: str  # "random" | "disagreement" | "infogain"


QUERY_METHODS: dict[str, QueryMethod] = {
    m.name: m
    for m in (
        QueryMethod("random", "ensemble", "random"),
        QueryMethod("ensemble-disagreement", "ensemble", "disagreement"),
        QueryMethod("ensemble-infogain", "ensemble", "infogain"),
        QueryMethod("dropout-disagreement", "dropout", "disagreement"),
        QueryMethod("dropout-infogain", "dropout", "infogain"),
    )
}

# Reward variants that need no preferences: the ground truth (the 100 of normalized
# scores), zero everywhere, and a constant equal to the dataset's mean reward.
REWARD_BASELINES = ("gt", "zero", "avg")
