"""Per-policy minibatches for a stacked group (rl/stacked.py): each policy draws its own uniform
rows from its own seeded generator, all gathered from one shared copy of the transitions."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from opal_pipeline.rl.trainer import minibatch_seed


@dataclass
class StackedBatch:
    """Minibatches of P policies: observations, next_observations (P, B, D); actions (P, B, A);
    rewards, terminals (P, B); extras: name -> (P, B). A field the algorithm does not read
    (``_Stack.reads``) is None: it was never gathered."""

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor | None
    next_observations: torch.Tensor | None
    terminals: torch.Tensor | None
    extras: dict[str, torch.Tensor]


ROW_FIELDS: tuple[str, ...] = ("observations", "actions", "next_observations", "terminals")
"""The per-row fields a StackedBatch can carry (shared by all policies); "rewards" is per policy."""


class BatchDrawer:
    """Per-policy uniform minibatches (with replacement), gathered into preallocated buffers
    (``index_select(out=)``: 178 us against 445 us for fresh indexing of 21 x 256 rows).

    Row tensors (N, k) are shared by all policies; `rewards` and every extra are (P, N) and are
    gathered at flat indices i * N + row. Only the fields given are gathered: `rows` holds the
    ROW_FIELDS the algorithm reads (observations and actions at least) and `rewards` is None
    when it reads none (AWR and BC: skipping the other three gathers is 1.08x per paper AWR step
    of 9 HalfCheetah policies, benchmarks/README.md (f)). Each row's draw is the same either way.
    """

    def __init__(self, rows: Mapping[str, torch.Tensor], rewards: torch.Tensor | None, seeds: Sequence[int],
                 batch_size: int, device: torch.device) -> None:
        self.rows, self.rewards, self.device = dict(rows), rewards, device
        self.n = rewards.shape[1] if rewards is not None else len(self.rows["observations"])
        self.batch_size, self.p = batch_size, len(seeds)
        self.generators = [torch.Generator().manual_seed(minibatch_seed(s)) for s in seeds]
        self.offsets = (torch.arange(self.p, device=device) * self.n).view(-1, 1)
        size = self.p * batch_size
        self.buffers = {k: torch.empty((size, *v.shape[1:]), dtype=v.dtype, device=device)
                        for k, v in self.rows.items()}
        self.extras: dict[str, torch.Tensor] = {}

    def draw(self) -> StackedBatch:
        idx = torch.stack([torch.randint(self.n, (self.batch_size,), generator=g) for g in self.generators])
        idx = idx.to(self.device)
        flat_rows = idx.view(-1)
        flat_policy = (idx + self.offsets).view(-1)
        out = {k: torch.index_select(v, 0, flat_rows, out=self.buffers[k]) for k, v in self.rows.items()}
        shape = (self.p, self.batch_size)
        per_step = {k: v.view(*shape, -1) for k, v in out.items() if k != "terminals"}
        return StackedBatch(
            observations=per_step["observations"], actions=per_step["actions"],
            next_observations=per_step.get("next_observations"),
            terminals=out["terminals"].view(shape) if "terminals" in out else None,
            rewards=(self.rewards.view(-1).index_select(0, flat_policy).view(shape)
                     if self.rewards is not None else None),
            extras={k: v.view(-1).index_select(0, flat_policy).view(shape) for k, v in self.extras.items()},
        )
