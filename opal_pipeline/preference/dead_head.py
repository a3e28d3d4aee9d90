"""A dead ReLU head at initialisation, and re-drawing it (an opt-in deviation from the paper).

The authors' dropout reward net ends in a ReLU (`DropoutNet`, utils.py:477). For some seeds the
initial head gives exactly 0 on nearly every state before any label: no pair then has a
gradient, the loss stays at log 2 and the relabelled reward is 0 everywhere
(docs/results/analysis/relu-head-zero-rewards.md). `draw_live_head` re-draws the initial
weights, from a new generator each time, until the head is alive on most states.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from opal_pipeline.preference.reward_models import RewardModel

MAX_DEAD_SHARE = 0.5
"""A head is dead when more than this share of the states give a reward of exactly 0."""

MAX_DRAWS = 10
"""Initial draws tried before giving up (the first is the authors' initialisation)."""


@torch.no_grad()
def zero_share(model: RewardModel, states: torch.Tensor) -> float:
    """Share of `states` (N, D) whose mask-free reward (the relabel stage's) is exactly 0."""
    return float((model.mean_reward(states) == 0).float().mean())


@dataclass(frozen=True)
class HeadDraw:
    """The initial network kept: which draw (0 = the authors' own) and the zero share of each draw tried."""

    model: RewardModel
    draw: int
    zero_shares: tuple[float, ...]


def draw_live_head(make: Callable[[int], RewardModel], states: torch.Tensor,
                   max_dead_share: float = MAX_DEAD_SHARE, max_draws: int = MAX_DRAWS) -> HeadDraw:
    """The first of `make(0)`, `make(1)`, ... whose zero share on `states` (N, D) is at most
    `max_dead_share`; if none of `max_draws` is, the one with the smallest share (the caller
    sees it in `zero_shares`)."""
    if max_draws < 1:
        raise ValueError(f"max_draws must be >= 1, got {max_draws}")
    shares: list[float] = []
    best: tuple[float, int, RewardModel] | None = None
    for draw in range(max_draws):
        model = make(draw)
        share = zero_share(model, states)
        shares.append(share)
        if best is None or share < best[0]:
            best = (share, draw, model)
        if share <= max_dead_share:
            break
    assert best is not None
    return HeadDraw(model=best[2], draw=best[1], zero_shares=tuple(shares))
