"""Several `policy` stage runs trained together as one stacked model, published one by one.

A group is P policy nodes that read the same dataset and share the algorithm, its network
shapes and every training setting (updates, batch size, replay buffer, logging); they differ
only in their reward (learned, gt, zero, avg) and seed. They train in one process with
`train_stacked`: the transitions are read once and shared by every policy, and each
policy's result is written as its own artifact, exactly the files `policy.run` writes.

The group is only a unit of scheduling, never of caching: each member keeps its own key
(the policy stage's key of its params and inputs), and which members form a group does not
enter any key. So a changed reward recomputes only the members that read it, a resumed
sweep trains only the members with no artifact yet, and a member cached by a one-at-a-time
run is reused by a batched one and vice versa (the manifest records which ran it). A member's
weights equal a one-at-a-time run's up to float rounding (a batched GEMM sums in another order
than P separate ones), as results already differ by CPU; the manifest's `group` entry says how
each artifact was trained.

Memory: before training, `estimate_group_bytes` is compared with the memory available to
this process; a group that does not fit is split into smaller groups trained one after
another, and a group that still runs out of memory (a RuntimeError or MemoryError from the
allocator) is halved and retried, down to single policies. Both are said in the log.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from opal_pipeline.data.schema import TransitionDataset, read_parquet
from opal_pipeline.rl.stacked import (
    STACKABLE,
    StackedResult,
    estimate_group_bytes,
    train_stacked,
)
from opal_pipeline.stages.base import is_out_of_memory
from opal_pipeline.stages.policy import PolicyParams, algorithm_params, trainer_updates, training_data
from opal_pipeline.stages.relabel import read_rewards

__all__ = ["STACKABLE", "GroupMember", "available_memory_bytes", "group_size_that_fits", "train_group"]

MEMORY_HEADROOM = 0.8  # share of the available memory a group may plan to use


@dataclass(frozen=True)
class GroupMember:
    """One policy node of a group: its key and label, the params its key hashes, its seed,
    and its learned-rewards file (None for the gt, zero and avg variants)."""

    key: str
    label: str
    params: PolicyParams
    seed: int
    rewards_file: Path | None = None


# publish(member, training data, result, its share of the wall seconds, size of the (sub)group)
Publisher = Callable[[GroupMember, TransitionDataset, StackedResult, float, int], None]
Failer = Callable[[GroupMember, BaseException], None]  # a member that cannot train even alone


def available_memory_bytes() -> int:
    """What this process may still allocate: MemAvailable, or less under a cgroup limit."""
    available = _meminfo_available()
    limit = _read_int(Path("/sys/fs/cgroup/memory.max"))
    used = _read_int(Path("/sys/fs/cgroup/memory.current"))
    if limit is not None and used is not None:
        available = min(available, max(limit - used, 0))
    return available


def _meminfo_available() -> int:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def group_size_that_fits(need: Callable[[int], int], n_members: int, budget: int) -> int:
    """The largest k <= n_members with need(k) <= budget (need grows with k); at least 1."""
    low, high = 1, n_members
    while low < high:
        mid = (low + high + 1) // 2
        if need(mid) <= budget:
            low = mid
        else:
            high = mid - 1
    return low


def _reward_matrix(members: list[GroupMember], full: TransitionDataset) -> tuple[TransitionDataset, np.ndarray]:
    """The shared training view of the data and the (P, N) float32 rewards, row i for member i,
    each normalised as its own policy stage would (filled row by row: no (P, N) temporaries)."""
    data, first = training_data(members[0].params, full, _learned(members[0]))
    rewards = np.empty((len(members), len(data)), dtype=np.float32)
    rewards[0] = first
    for i, member in enumerate(members[1:], start=1):
        _, rewards[i] = training_data(member.params, full, _learned(member))
    return data, rewards


def _learned(member: GroupMember) -> np.ndarray | None:
    return read_rewards(member.rewards_file) if member.rewards_file is not None else None


def train_group(members: list[GroupMember], dataset_file: Path, publish: Publisher, fail: Failer, *,
                device: str = "cpu", threads: int | None = None, log: Callable[[str], None] = print,
                progress: Callable[[int, int], None] | None = None) -> None:
    """Train `members` (which share everything but reward and seed) and `publish` each result
    as soon as its (sub)group finishes; a single policy that runs out of memory goes to `fail`
    and the others carry on. See the module docstring for the memory rules."""
    full = read_parquet(dataset_file)
    data, rewards = _reward_matrix(members, full)
    del full
    p = members[0].params
    params = algorithm_params(p)

    def need(k: int) -> int:
        try:
            return estimate_group_bytes(p.algorithm, params, data.obs_dim, data.act_dim, k, len(data),
                                        p.batch_size)
        except (RuntimeError, MemoryError) as err:  # the estimate itself could not build the networks
            if not is_out_of_memory(err):
                raise
            return 1 << 62

    budget = int(MEMORY_HEADROOM * available_memory_bytes())
    size = group_size_that_fits(need, len(members), budget)
    if size < len(members):
        parts = math.ceil(len(members) / size)
        size = math.ceil(len(members) / parts)
        log(f"policy group of {len(members)} ({p.algorithm}, {members[0].label}): needs about "
            f"{need(len(members)) / 2**30:.1f} GiB, {budget / 2**30:.1f} GiB available; "
            f"split into {parts} groups of up to {size}")
    pending = [range(start, min(start + size, len(members))) for start in range(0, len(members), size)]
    while pending:
        rows = pending.pop(0)
        error = _train_chunk(members, rewards, data, rows, publish, device, threads, progress)
        if error is None:
            continue
        if len(rows) == 1:
            fail(members[rows.start], error)
            continue
        half = rows.start + len(rows) // 2
        log(f"policy group of {len(rows)} ({p.algorithm}, {members[rows.start].label}) ran out of memory "
            f"({str(error).splitlines()[0][:160]}); retrying as groups of {half - rows.start} and {rows.stop - half}")
        pending[:0] = [range(rows.start, half), range(half, rows.stop)]


def _train_chunk(members: list[GroupMember], rewards: np.ndarray, data: TransitionDataset, rows: range,
                 publish: Publisher, device: str, threads: int | None,
                 progress: Callable[[int, int], None] | None = None) -> BaseException | None:
    """Train members[rows] as one stacked model and publish them; returns the out-of-memory
    error instead if it ran out (after its tensors are freed), raises any other error."""
    p = members[rows.start].params
    start = time.perf_counter()
    try:
        results = train_stacked(p.algorithm, algorithm_params(p), data, rewards[rows.start:rows.stop],
                                [members[i].seed for i in rows], n_updates=trainer_updates(p),
                                batch_size=p.batch_size, log_every=p.log_every, device=device,
                                threads=threads, progress=progress)
    except (RuntimeError, MemoryError) as err:
        if not is_out_of_memory(err):
            raise
        error = err.with_traceback(None)  # drop the frames (and the tensors they hold)
    else:
        share = (time.perf_counter() - start) / len(rows)
        for i, result in zip(rows, results):
            publish(members[i], data, result, share, len(rows))
        return None
    if torch.device(device).type == "cuda":
        torch.cuda.empty_cache()
    return error
