"""The sampled-action return of every checkpoint of a behaviour run: which could be "medium".

    PYTHONPATH=. python scripts/behaviour_candidates.py hopper stores/checkpoints/behaviour/<key> \
        --to-step 150000 --out candidates.csv

A run keeps a policy file per evaluation (progress.json); the run picks "medium" by the mean
of a few deterministic episodes, but the datasets are made of sampled actions (D4RL's
collect_data.py), so a checkpoint in the band by the one can fall outside it by the other.
This rolls out `--episodes` sampled-action episodes of each checkpoint (start states seeded
0, 1, ...; the policy's noise seeded 0, as `export_levels`) and writes, per checkpoint: step,
the run's deterministic mean, the sampled mean and standard deviation. Torch single-threaded.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import torch

from opal_pipeline.data.d4rl_recipes import get_behaviour_env
from opal_pipeline.rl.online import Progress
from opal_pipeline.stages.behaviour import sampled_returns

FIELDS = ("step", "deterministic_mean", "deterministic_episodes", "sampled_mean", "sampled_std", "sampled_episodes")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env")
    parser.add_argument("folder", type=Path, help="a behaviour run's checkpoint folder (progress.json and policies)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--from-step", type=int, default=0)
    parser.add_argument("--to-step", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None, help="CSV to write (else stdout only)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    get_behaviour_env(args.env)  # an unknown env fails before any file is read
    progress = Progress.read(args.folder)
    if progress is None:
        parser.error(f"{args.folder}: no progress.json (not a behaviour checkpoint folder)")
    rows = []
    for evaluation in progress.evaluations:
        if evaluation.step < args.from_step or (args.to_step is not None and evaluation.step > args.to_step):
            continue
        result = sampled_returns(args.env, args.folder / evaluation.policy_file, args.episodes)
        row = {"step": evaluation.step, "deterministic_mean": round(evaluation.mean, 1),
               "deterministic_episodes": len(evaluation.returns),
               "sampled_mean": round(float(result.returns.mean()), 1),
               "sampled_std": round(float(result.returns.std()), 1), "sampled_episodes": args.episodes}
        rows.append(row)
        print(",".join(str(row[f]) for f in FIELDS), flush=True)
    if args.out is not None:
        with args.out.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=FIELDS)
            writer.writeheader()
            writer.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
