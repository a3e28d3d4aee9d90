"""What every stage shares: its context, its output, and the registry of stage functions.

A stage is a pure function `run(ctx) -> StageOutput`: it reads its upstream artifacts and
params from `ctx`, writes its files into `ctx.out`, and returns metrics. It knows nothing
of Ray or MLflow; the store publishes what it wrote, the orchestrator logs what it returned.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from opal_pipeline.preference.labelers import Labeler
from opal_pipeline.stages.params import StageParams
from opal_pipeline.store.artifact_store import Artifact

METRICS_FILE = "metrics.json"
LEFT_OUT_FILE = "left_out.json"
"""Metrics a stage could not compute, each with the reason (e.g. no ground truth), never NaN."""

Series = dict[str, list[tuple[int, float]]]


def is_out_of_memory(err: BaseException) -> bool:
    """numpy's MemoryError, torch's CPU allocator failure (a RuntimeError "can't allocate
    memory") or its CUDA one (torch.OutOfMemoryError, "CUDA out of memory")."""
    text = str(err)
    return isinstance(err, MemoryError) or (isinstance(err, RuntimeError) and (
        "can't allocate memory" in text or "out of memory" in text))


@dataclass(frozen=True)
class StageContext:
    """params: the stage's typed params (its StageDef's `params` class); inputs: role -> upstream artifact;
    out: an empty folder to write into; seed: derived from the params; threads: torch
    threads this stage may use; labeler_for: dataset file -> labeler (reward stage only);
    device: "cpu" or "cuda", the latter only for a stage declared `gpu` running where a GPU
    was granted (rl/device.py); checkpoint_root: the store's ``checkpoints/`` folder, where a
    stage may keep state that outlives a failed attempt (None: no store, nothing to keep).

    progress(done, total, unit, note=""): how far the stage is, e.g. (3000, 10000, "updates");
    log_metrics(step, {name: value}): series points while the stage runs (they reach the
    tracker at once; the same points in the returned StageOutput are not logged twice).
    Both are cheap to call often: the orchestrator throttles them."""

    params: Any
    inputs: dict[str, Artifact]
    out: Path
    seed: int
    threads: int = 1
    labeler_for: Callable[[Path, Any], Labeler] | None = None
    progress: Callable[..., None] = lambda done, total, unit="", note="": None
    log_metrics: Callable[[int, dict[str, float]], None] = lambda step, values: None
    device: str = "cpu"
    checkpoint_root: Path | None = None


@dataclass
class StageOutput:
    """Scalar metrics (name -> value), step series (name -> [(step, value)]) and what the
    manifest should record besides (`record`, not read back from the cache)."""

    metrics: dict[str, float] = field(default_factory=dict)
    series: Series = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)  # extra manifest entries (JSON), e.g. a digest of the labels used

    def write(self, folder: Path) -> None:
        (folder / METRICS_FILE).write_text(json.dumps({"metrics": self.metrics, "series": self.series},
                                                      allow_nan=True, sort_keys=True))

    @classmethod
    def read(cls, folder: Path) -> "StageOutput":
        path = folder / METRICS_FILE
        if not path.is_file():
            return cls()
        data = json.loads(path.read_text())
        series = {k: [(int(s), float(v)) for s, v in points] for k, points in data["series"].items()}
        return cls(metrics={k: float(v) for k, v in data["metrics"].items()}, series=series)


class UpdateMeter:
    """Reports a training loop's updates through a context without touching the loop: it wraps
    `algo.update` (the instance's, not the class's), counts calls, and sends `progress` and the
    window-mean metrics every `log_every` updates, the same means the loop returns at the end.
    A loop resumed at update `start` (rl/checkpoints.py) carries on its window (`sums` over
    `window` updates); progress then counts this attempt's updates, so the ETA is its pace."""

    def __init__(self, ctx: StageContext, total: int, log_every: int, prefix: str = "train/",
                 start: int = 0, sums: dict[str, float] | None = None, window: int = 0):
        self.ctx, self.total, self.log_every, self.prefix = ctx, total, log_every, prefix
        self.start = self.done = start
        self.sums: dict[str, float] = dict(sums or {})
        self.window = window
        self.note = f"resumed at update {start:,}" if start else ""

    def wrap(self, algo: Any) -> Any:
        update = algo.update

        def counted(batch: Any) -> dict[str, float]:
            metrics = update(batch)
            self.step(metrics)
            return metrics

        algo.update = counted
        return algo

    def unwrap(self, algo: Any) -> None:
        algo.__dict__.pop("update", None)

    def step(self, metrics: dict[str, float]) -> None:
        self.done += 1
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
        self.window += 1
        if self.done % self.log_every == 0 or self.done == self.total:
            self.ctx.log_metrics(self.done, {self.prefix + k: v / self.window for k, v in self.sums.items()})
            self.sums, self.window = {}, 0
        self.ctx.progress(self.done - self.start, self.total - self.start, "updates", self.note)


def write_left_out(folder: Path, reasons: dict[str, str]) -> None:
    """Record in `folder` the metrics left out (name -> reason); nothing when none is."""
    if reasons:
        (folder / LEFT_OUT_FILE).write_text(json.dumps(reasons, sort_keys=True, indent=1) + "\n")


@dataclass(frozen=True)
class StageDef:
    """A stage's name, its behaviour version (bump it when outputs change), its function, the
    class of its typed params (stages/params.py: what its key hashes), and what it needs to be
    placed: `memory_mb`, an estimate of its peak memory that Ray reserves (a scheduling hint,
    not a limit; CPUs are the node's threads), and `gpu`, whether it uses a GPU where the
    cluster has one (it runs on the CPU otherwise)."""

    name: str
    version: int
    run: Callable[[StageContext], StageOutput]
    params: type[StageParams]
    memory_mb: int = 512
    gpu: bool = False
