"""Timing helpers shared by the benchmarks: best-of timings, interleaved comparisons, the
matrix-multiply peak of this machine measured in the same run.

Every figure that is asserted is a ratio of two timings taken side by side in one process
(interleaved round-robin, best of several repeats), so a busy machine slows both sides
alike. Best-of (the minimum) is used because load only ever makes a run slower.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable

import torch


@dataclass
class Figure:
    """One benchmark line. `ratio` is asserted against its floor (if the floor table has one);
    `info` lines carry the absolute figures behind it (printed, never asserted)."""

    name: str
    ratio: float
    info: str = ""


@dataclass
class Report:
    figures: list[Figure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def add(self, name: str, ratio: float, info: str = "") -> None:
        self.figures.append(Figure(name, float(ratio), info))
        print(f"    {name} = {ratio:.3f}  {info}", flush=True)

    def note(self, line: str) -> None:
        self.notes.append(line)
        print(f"    . {line}", flush=True)


def best_time(fn: Callable[[], object], repeats: int = 5, min_seconds: float = 0.0) -> float:
    """Minimum wall time of one call of fn over `repeats` calls (at least `min_seconds` in all)."""
    fn()  # warm-up
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_seconds:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def interleaved(fns: dict[str, Callable[[], object]], repeats: int = 5) -> dict[str, float]:
    """Best-of wall time per call for each fn, the calls interleaved round-robin."""
    for fn in fns.values():
        fn()  # warm-up
    best = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t)
    return best


def matmul_peak(threads: int, sizes: tuple[int, ...] = (512, 1024), repeats: int = 10) -> float:
    """float32 GEMM GFLOP/s of this machine at `threads` torch threads (best over sizes, best-of)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        best = 0.0
        for n in sizes:
            a, b = torch.randn(n, n), torch.randn(n, n)
            best = max(best, 2 * n ** 3 / best_time(lambda: a @ b, repeats) / 1e9)
        return best
    finally:
        torch.set_num_threads(previous)


def loadavg() -> str:
    try:
        return open("/proc/loadavg").read().split(" ")[0:3].__str__()
    except OSError:
        return "n/a"


def cpu_count() -> int:
    return os.cpu_count() or 1
