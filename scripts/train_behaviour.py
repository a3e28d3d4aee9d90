"""Train (or resume) the behaviour stage's SAC run of one env, stopping at a wall-clock budget.

    python scripts/train_behaviour.py hopper --store stores --hours 1.2
    python scripts/train_behaviour.py hopper --store stores --export FOLDER --command "..."

`--export` ships the levels reached into a level folder (opal_pipeline/data/behaviour_policies/
<env>); `--add expert` adds that level alone to a folder already shipped, keeping its others.

Checkpoints go to ``<store>/checkpoints/behaviour/<key>`` (stages/behaviour.py); rerunning the
same command resumes from the last one. Torch runs single-threaded (bit-exact resume). When the
run reaches its total steps, finish it with ``opal-pipe datasets build <env>-medium
--train-behaviour`` (which publishes the stage) or keep calling this script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from opal_pipeline.reporting.results_data import cpu_model
from opal_pipeline.stages.behaviour import (
    add_levels,
    behaviour_params,
    checkpoint_folder,
    export_levels,
    make_run,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env")
    parser.add_argument("--store", type=Path, default=Path("stores"))
    parser.add_argument("--hours", type=float, default=1.0, help="stop at the first checkpoint after this")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--export", type=Path, default=None,
                        help="instead of training: write the levels reached so far into this folder")
    parser.add_argument("--add", action="append", choices=("expert",), default=None,
                        help="with --export: add only this level to the level folder there, keeping its "
                             "other levels (a medium shipped from an earlier run)")
    parser.add_argument("--command", default="", help="with --export: the training command to record")
    parser.add_argument("--machine", default="",
                        help="with --export: how it trained (load, other jobs); the CPU model is added")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    params = behaviour_params(args.env, args.seed)
    if args.export is not None:
        machine = f"{cpu_model()}, torch 1 thread" + (f", {args.machine}" if args.machine else "")
        if args.add:
            provenance = add_levels(args.store, params, args.export, tuple(args.add), args.command, machine)
        else:
            provenance = export_levels(args.store, params, args.export, args.command, machine)
        print(json.dumps(provenance["levels"], indent=1))
        return 0
    folder = checkpoint_folder(args.store, params)
    print(f"checkpoints: {folder}", flush=True)
    start = time.perf_counter()
    run = make_run(params, folder, log=lambda message: print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True))
    progress = run.run(stop_after_s=progress_budget(run, args.hours))
    print(f"stopped at step {progress.step} after {time.perf_counter() - start:.0f} s this call "
          f"({progress.wall_s:.0f} s of training in all)", flush=True)
    return 0


def progress_budget(run, hours: float) -> float:
    """stop_after_s counts the run's whole training time, so add what earlier calls used."""
    return run.progress.wall_s + hours * 3600.0


if __name__ == "__main__":
    sys.exit(main())
