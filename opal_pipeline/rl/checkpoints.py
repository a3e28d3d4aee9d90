"""Resumable checkpoints of an offline training run (rl/trainer.py): everything the loop needs
to go on from update `step` exactly as if it had never stopped.

A checkpoint is one safetensors file, written whole or not at all (store/atomic.py):

* ``algorithm.<name>``: the algorithm's ``state_dict()`` (weights, targets, optimiser moments,
  its own sampling generator, its update counter);
* ``trainer.minibatch_rng``: the state of the loop's minibatch generator;
* ``extras.<name>``: the per-transition fields of the last ``prepare`` (N rows each), so a run
  resumed between two refreshes sees the fields the uninterrupted run saw;
* metadata ``opal.trainer``: JSON of the step, the metric series logged so far (every full
  ``log_every`` window) and the sums of the window in progress.

Files are named ``step-<step>.safetensors`` (periodic) and ``step-<step>-end.safetensors`` (the
last update of a run). A run of N updates resumes from the newest checkpoint at or before N, so
a longer run of the same settings continues a shorter one instead of starting over: that is
how a convergence check measures 20k, 40k and 80k updates for the cost of 80k. Periodic
checkpoints older than the newest are deleted; end checkpoints stay (each is a starting point
for a longer run). Nothing here is ever read as a result: deleting the folder costs only time.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from opal_pipeline.store.atomic import atomic_output

METADATA_KEY = "opal.trainer"
FORMAT = 1


@dataclass
class TrainerCheckpoint:
    """The state of a training loop after `step` updates.

    algorithm: the algorithm's state_dict; minibatch_rng: the loop generator's state (uint8);
    extras: the last prepare()'s (N, ...) fields; series: the logged windows so far, one dict per
    `log_every` updates ({"step": s, metric: mean}); window_sums / window_counts: the running
    sums of the window in progress (rl/trainer.MetricWindow)."""

    step: int
    algorithm: dict[str, torch.Tensor]
    minibatch_rng: torch.Tensor
    extras: dict[str, torch.Tensor] = field(default_factory=dict)
    series: list[dict[str, float]] = field(default_factory=list)
    window_sums: dict[str, float] = field(default_factory=dict)
    window_counts: dict[str, int] = field(default_factory=dict)


class CheckpointFolder:
    """The checkpoints of one run's settings in `folder`, written every `every` updates (None:
    only at the end of a run)."""

    def __init__(self, folder: Path | str, every: int | None = None) -> None:
        if every is not None and (not isinstance(every, int) or every <= 0):
            raise ValueError(f"CheckpointFolder: 'every' must be a positive int or None (got {every!r})")
        self.folder, self.every = Path(folder), every

    def due(self, step: int) -> bool:
        """Whether a periodic checkpoint falls after update `step` (1-based count)."""
        return self.every is not None and step % self.every == 0

    def steps(self) -> list[tuple[int, Path]]:
        """(step, file) of every complete checkpoint, oldest first."""
        found = []
        for path in self.folder.glob("step-*.safetensors"):
            stem = path.name[len("step-"):-len(".safetensors")].removesuffix("-end")
            if stem.isdigit():
                found.append((int(stem), path))
        return sorted(found)

    def latest(self, at_most: int) -> TrainerCheckpoint | None:
        """The newest checkpoint of `at_most` updates or fewer, or None."""
        usable = [(step, path) for step, path in self.steps() if step <= at_most]
        return read_checkpoint(usable[-1][1]) if usable else None

    def save(self, checkpoint: TrainerCheckpoint, end: bool = False) -> Path:
        """Write `checkpoint` (atomically) and delete the older periodic ones; returns its file."""
        self.folder.mkdir(parents=True, exist_ok=True)
        for stray in self.folder.glob(".step-*.tmp"):  # left by a killed write (one writer per folder)
            stray.unlink(missing_ok=True)
        name = f"step-{checkpoint.step:010d}{'-end' if end else ''}.safetensors"
        tensors = {f"algorithm.{k}": v.detach().cpu().contiguous() for k, v in checkpoint.algorithm.items()}
        tensors.update({f"extras.{k}": v.detach().cpu().contiguous() for k, v in checkpoint.extras.items()})
        tensors["trainer.minibatch_rng"] = checkpoint.minibatch_rng.cpu().contiguous()
        meta = {"format": FORMAT, "step": checkpoint.step, "series": checkpoint.series,
                "window_sums": checkpoint.window_sums, "window_counts": checkpoint.window_counts}
        with atomic_output(self.folder / name) as tmp:
            save_file(tensors, tmp, metadata={METADATA_KEY: json.dumps(meta, allow_nan=True)})
        for step, path in self.steps():
            if step < checkpoint.step and not path.name.endswith("-end.safetensors"):
                path.unlink(missing_ok=True)
        return self.folder / name


def read_checkpoint(path: Path | str) -> TrainerCheckpoint:
    """The checkpoint in `path`; ValueError naming the file if it is not one."""
    path = Path(path)
    try:
        with safe_open(path, framework="pt") as handle:
            meta = json.loads((handle.metadata() or {})[METADATA_KEY])
            tensors = {key: handle.get_tensor(key) for key in handle.keys()}
    except Exception as err:  # safetensors' own error, a missing key, bad JSON, an unreadable file
        raise ValueError(f"{path}: not a training checkpoint ({type(err).__name__}: {err}); "
                         f"delete it to train from the start") from err
    if meta.get("format") != FORMAT or "trainer.minibatch_rng" not in tensors:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')!r}; expected {FORMAT}")

    def under(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}

    return TrainerCheckpoint(
        step=int(meta["step"]), algorithm=under("algorithm."), minibatch_rng=tensors["trainer.minibatch_rng"],
        extras=under("extras."), series=list(meta["series"]),
        window_sums={k: float(v) for k, v in meta["window_sums"].items()},
        window_counts={k: int(v) for k, v in meta["window_counts"].items()},
    )
