"""The offline training loop: uniform minibatches, the prepare schedule, averaged metrics.

The loop owns all training-time randomness (one ``torch.Generator`` seeded from ``seed``) and
never logs: it returns the metric series and the stage decides where it goes. Reward choice
and normalisation are the caller's business; ``rewards`` is used as given. Given a
``CheckpointFolder`` (rl/checkpoints.py) it saves its whole state there and, given the
checkpoint to resume from, goes on from it exactly as the uninterrupted run would.
"""

from __future__ import annotations

import numpy as np
import torch

from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.rl.base import Batch, DatasetTensors, OfflineAlgorithm
from opal_pipeline.rl.checkpoints import CheckpointFolder, TrainerCheckpoint
from opal_pipeline.store.keys import sub_seed


def train(
    algo: OfflineAlgorithm,
    dataset: TransitionDataset,
    rewards: np.ndarray,
    *,
    n_updates: int,
    batch_size: int,
    seed: int,
    log_every: int = 1000,
    device: str = "cpu",
    checkpoints: CheckpointFolder | None = None,
    resume: TrainerCheckpoint | None = None,
) -> list[dict[str, float]]:
    """Run `n_updates` updates of `algo` on minibatches drawn uniformly with replacement.

    dataset: N transitions; rewards: (N,) float, the reward the algorithm optimises (learned,
    ground truth, zero or constant). ``algo.prepare`` runs before the first update and then
    every ``algo.refresh_period`` updates (0 = never again); the per-transition fields it
    returns reach ``update`` as ``batch.extras``. Returns one dict per `log_every` updates (and
    one for the last), ``{"step": updates so far, metric: mean over the window, ...}``.
    `device`: where the batches go (the algorithm's device, see rl/device.py); indices are
    drawn on the CPU either way, so both devices see the same minibatches.

    `checkpoints`: where to save the loop's state every ``checkpoints.every`` updates and after
    the last. `resume`: a checkpoint of this run's settings at step s <= n_updates; the caller
    has loaded ``resume.algorithm`` into `algo` (before moving it to its device), and the loop
    restores its own state and runs updates s + 1 .. n_updates. The result equals the
    uninterrupted run's: same minibatches, same prepare() fields, same metric windows.
    """
    for name, value in (("n_updates", n_updates), ("batch_size", batch_size), ("log_every", log_every)):
        if not isinstance(value, int) or value <= 0:
            raise ValueError(f"train: '{name}' must be a positive int (got {value!r})")
    data = DatasetTensors.from_dataset(dataset, rewards)
    n = len(data)
    terminals = data.terminals.float()
    refresh_due = refresh_schedule(algo)
    generator = torch.Generator().manual_seed(seed)
    on_gpu = torch.device(device).type != "cpu"
    if on_gpu:  # the whole dataset on the device once; prepare() still gets the CPU copy
        target = torch.device(device)
        rows = {"observations": data.observations.to(target), "actions": data.actions.to(target),
                "rewards": data.rewards.to(target), "next_observations": data.next_observations.to(target),
                "terminals": terminals.to(target)}
    else:
        rows = {"observations": data.observations, "actions": data.actions, "rewards": data.rewards,
                "next_observations": data.next_observations, "terminals": terminals}

    extras_cpu: dict[str, torch.Tensor] = {}
    extras: dict[str, torch.Tensor] = {}
    series: list[dict[str, float]] = []
    window = MetricWindow()
    start = 0
    if resume is not None:
        if not 0 < resume.step <= n_updates:
            raise ValueError(f"train: cannot resume from step {resume.step} of a {n_updates}-update run")
        start, series = resume.step, list(resume.series)
        generator.set_state(resume.minibatch_rng.clone())
        window.sums, window.counts = dict(resume.window_sums), dict(resume.window_counts)
        extras_cpu = _checked_extras(dict(resume.extras), n, "checkpoint")
        extras = {k: v.to(target) for k, v in extras_cpu.items()} if on_gpu else extras_cpu

    def save(step: int, end: bool) -> None:
        assert checkpoints is not None
        checkpoints.save(TrainerCheckpoint(
            step=step, algorithm=algo.state_dict(), minibatch_rng=generator.get_state(),
            extras=extras_cpu, series=list(series),
            window_sums=dict(window.sums), window_counts=dict(window.counts)), end=end)

    for step in range(start, n_updates):
        if refresh_due(step):
            extras_cpu = _checked_extras(algo.prepare(data), n, type(algo).__name__)
            extras = {k: v.to(target) for k, v in extras_cpu.items()} if on_gpu else extras_cpu
        idx = torch.randint(n, (batch_size,), generator=generator)
        if on_gpu:
            idx = idx.to(target)
        batch = Batch(
            observations=rows["observations"][idx],
            actions=rows["actions"][idx],
            rewards=rows["rewards"][idx],
            next_observations=rows["next_observations"][idx],
            terminals=rows["terminals"][idx],
            extras={k: v[idx] for k, v in extras.items()},
        )
        window.add(algo.update(batch))
        done = step + 1
        end = done == n_updates
        if done % log_every == 0:
            series.append({"step": done, **window.means()})
        if checkpoints is not None and (end or checkpoints.due(done)):
            save(done, end)  # closed windows in the series, the open one as sums
        if end and done % log_every:  # the last, partial window (a longer run carries it on)
            series.append({"step": done, **window.means()})
    if start == n_updates and n_updates % log_every:  # resumed at the very end: close its window
        series.append({"step": n_updates, **window.means()})
    return series


def minibatch_seed(seed: int) -> int:
    """The trainer seed stages/policy.py gives a policy of init seed `seed` (rl/stacked.py
    seeds each stacked policy's minibatch generator the same way)."""
    return sub_seed(seed, "rl/minibatches")


def refresh_schedule(algo: object):
    """step -> bool: whether ``prepare`` runs before update `step` (0-based). The algorithm's own
    ``refresh_due`` when it has one (AWR), else step 0 and every ``refresh_period`` updates."""
    due = getattr(algo, "refresh_due", None)
    if due is not None:
        return lambda step: step == 0 or due(step)
    period = int(getattr(algo, "refresh_period", 0))
    return lambda step: step == 0 or (period > 0 and step % period == 0)


class MetricWindow:
    """Running sums of per-update metrics; each key is averaged over the updates that reported
    it (AWR's critic and actor steps log different keys)."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, metrics: dict[str, float]) -> None:
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
            self.counts[key] = self.counts.get(key, 0) + 1

    def means(self) -> dict[str, float]:
        """The window's means, then a fresh window."""
        out = {k: v / self.counts[k] for k, v in self.sums.items()}
        self.sums, self.counts = {}, {}
        return out


def _checked_extras(extras: dict[str, torch.Tensor], n: int, owner: str) -> dict[str, torch.Tensor]:
    """`extras` after checking each is a tensor with N rows."""
    for key, value in extras.items():
        if not torch.is_tensor(value) or value.shape[:1] != (n,):
            shape = tuple(value.shape) if torch.is_tensor(value) else type(value).__name__
            raise ValueError(f"{owner}.prepare: field '{key}' is {shape}; expected a tensor of {n} rows")
    return extras
