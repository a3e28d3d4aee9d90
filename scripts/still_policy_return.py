"""The return of the policy that does nothing (action 0 at every step) in a task's env, and
its normalized score against the committed GT and random-policy returns of that task.

    PYTHONPATH=. python scripts/still_policy_return.py halfcheetah-random

A Table 2 row whose methods all score near this policy's score cannot tell the methods apart:
their policies learned to stand still (docs/results/analysis/halfcheetah-standing-still.md).
The episodes are the evaluation stage's (lockstep rollouts, episode e reset with seed
`--seed` + e, the task's episode length). GT is the mean over seeds of the committed rows of
`--variant` (default: the task's only variant; ambiguity is an error).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

from opal_pipeline.data.tasks import get_task
from opal_pipeline.evaluation.rollouts import rollout_returns
from opal_pipeline.reporting.results_data import read_all, unique_cells

DATA = Path(__file__).resolve().parents[1] / "docs" / "results" / "data"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data", type=Path, default=DATA, help="the committed per-cell rows")
    parser.add_argument("--variant", default=None)
    args = parser.parse_args(argv)
    task = get_task(args.task)
    probe = task.make_env(None)
    act_dim = probe.action_space.shape[0]
    probe.close()
    still = lambda observations: np.zeros((len(observations), act_dim), np.float32)  # noqa: E731
    result = rollout_returns(task.make_env, still, args.episodes, args.seed, task.episode_steps)
    mean = float(result.returns.mean())
    print(f"{args.task}: action 0 for {task.episode_steps} steps, {args.episodes} episodes: "
          f"return {mean:.2f} +- {float(result.returns.std()):.2f}")
    rows, _ = unique_cells(read_all(args.data))
    gt = [r for r in rows if r.task == args.task and r.method == "gt" and np.isfinite(r.raw_return)]
    variants = sorted({r.variant for r in gt})
    if args.variant is not None:
        gt = [r for r in gt if r.variant == args.variant]
    elif len(variants) > 1:
        parser.error(f"{args.task} has GT rows in {len(variants)} variants; pick one with --variant: {variants}")
    if not gt:
        print(f"no committed GT rows of {args.task} under {args.data}: no normalized score")
        return 0
    gt_mean, random_return = statistics.fmean(r.raw_return for r in gt), gt[0].random_return
    score = 100.0 * (mean - random_return) / (gt_mean - random_return)
    print(f"normalized: {score:.1f} (GT {gt_mean:.2f} over {len(gt)} seeds = 100, random policy {random_return:.2f} = 0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
