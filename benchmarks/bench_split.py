"""(i) A task's stacked policies on 2 cores: one group on 2 threads, or two half groups side by side?

    python benchmarks/bench_split.py [--policies 21] [--steps 300]

Times, as wall clock of whole processes started together (what a sweep waits for), the same
AWR paper-protocol steps (obs 4, act 2, [128, 64], the 50,000-row buffer) of `--policies`
policies two ways, alternated over `--repeats` rounds, best of each:

- one stacked group of all of them in one process with torch on 2 threads;
- two stacked groups of half of them, one process each, 1 thread each, run at the same time
  (what `rl.group_size` = half the policies does on 2 cores: orchestration/groups.split_group).

Prints both wall times and their ratio (> 1: the split is faster). Wall time, not CPU time,
because the question is what two busy cores lose to each other; run it on an idle machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHILD = """
import sys, time, numpy as np, torch
sys.path.insert(0, {root!r})
torch.set_num_threads({threads})
from benchmarks.bench_stacked import StackedSteps, step_indices, synthetic_dataset
from opal_pipeline.rl.awr import PAPER_PARAMS
data = synthetic_dataset(50_000, 4, 2)
rewards = np.random.default_rng(1).standard_normal(({policies}, 50_000)).astype(np.float32)
steps = StackedSteps(PAPER_PARAMS, data, rewards, step_indices(PAPER_PARAMS, {steps}))
steps()  # warm up: first-call allocations and kernel selection
print("ready", flush=True)
sys.stdin.readline()  # start together
t = time.perf_counter(); steps(); print(time.perf_counter() - t, flush=True)
"""


def run_together(specs: list[tuple[int, int]], steps: int) -> float:
    """Wall seconds from a common start until the last of the processes (policies, threads) ends."""
    procs = [subprocess.Popen([sys.executable, "-c", CHILD.format(root=str(ROOT), threads=t, policies=p, steps=steps)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for p, t in specs]
    for proc in procs:
        assert proc.stdout.readline().strip() == "ready"
    start = time.perf_counter()
    for proc in procs:
        proc.stdin.write("go\n")
        proc.stdin.flush()
    for proc in procs:
        proc.wait()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", type=int, default=21)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    half = (args.policies + 1) // 2
    one, split = float("inf"), float("inf")
    for _ in range(args.repeats):  # alternated, so drifting load touches both alike
        one = min(one, run_together([(args.policies, 2)], args.steps))
        split = min(split, run_together([(half, 1), (args.policies - half, 1)], args.steps))
    print(f"{args.policies} policies, {args.steps} AWR paper steps: one 2-thread group {one / args.steps * 1e3:.2f} "
          f"ms/step; two 1-thread groups of {half} and {args.policies - half} side by side "
          f"{split / args.steps * 1e3:.2f} ms/step; split/one speed-up = {one / split:.2f}x")


if __name__ == "__main__":
    main()
