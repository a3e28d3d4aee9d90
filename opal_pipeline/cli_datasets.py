"""`opal-pipe datasets list|build` and `opal-pipe ingest`: the CLI glue for opal_pipeline.data.

``register(app)`` adds a ``datasets`` sub-app (``list``, ``build``) and a top-level ``ingest``
command to the main typer app.  Every file is written atomically: a temporary file in the
same folder, fsync, ``os.replace``; a failure leaves no partial file behind.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from opal_pipeline.cli_common import fail
from opal_pipeline.data.loading import load_any, provenance_of
from opal_pipeline.data.schema import DatasetError, TransitionDataset, write_parquet


def write_atomic(data: TransitionDataset, out: Path, provenance: dict | None = None) -> None:
    """Write `data` as Parquet to `out` (with `provenance` in its metadata) via a temp file in
    the same folder, fsync and os.replace; a failure leaves no partial file."""
    from opal_pipeline.store.atomic import atomic_output

    with atomic_output(out) as tmp:
        write_parquet(data, tmp, provenance)


def _summary(data: TransitionDataset) -> str:
    import numpy as np

    from opal_pipeline.data.behaviour_library import episode_return_summary

    returns = episode_return_summary(data) if data.has_truth else {}
    return (f"{len(data)} transitions, {len(np.unique(data.episode_ids))} episodes, obs {data.obs_dim}, "
            f"act {data.act_dim}, " + (f"gt mean {float(data.gt_rewards.mean()):.4g}, mean episode return "
                                       f"{returns['complete_mean']:.1f} over {returns['complete_episodes']:.0f} "
                                       "complete episodes" if data.has_truth else "no reward column"))


def list_datasets() -> None:
    """Every task: name, family, default size (or what it waits for), source and reference scores."""
    from opal_pipeline.data.behaviour_library import listed_size
    from opal_pipeline.data.tasks import TASKS

    rows = [("task", "family", "size", "source", "reference scores")]
    for task in TASKS.values():
        size = "needs data" if task.needs_data else (listed_size(task.name, task.default_steps)
                                                     or f"{task.default_steps:,}")
        refs = ", ".join(f"{k} {v:.4g}" for k, v in task.reference_scores.items()) or "-"
        rows.append((task.name, task.family, size, task.source, refs))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    for row in rows:
        typer.echo("  ".join(cell.ljust(w) for cell, w in zip(row[:4], widths)) + "  " + row[4])


def build_dataset(
    task: str = typer.Argument(..., help="task name (opal-pipe datasets list)"),
    out: Path = typer.Option(..., "--out", help="Parquet file to write"),
    steps: Optional[int] = typer.Option(None, "--steps", help="transitions (default: the task's size)"),
    seed: int = typer.Option(0, "--seed", help="seed of the generator"),
    action_noise: float = typer.Option(0.5, "--action-noise", help="controller action noise (mazes)"),
    train_behaviour: bool = typer.Option(False, "--train-behaviour",
                                         help="D4RL-style levels: train the SAC behaviour policy if it is not shipped"),
    store: Path = typer.Option(Path("stores"), "--store", help="with --train-behaviour: the artifact store"),
) -> None:
    """Generate a task's dataset into a Parquet file."""
    from opal_pipeline.data.tasks import get_task

    try:
        spec = get_task(task)
    except ValueError as err:
        fail(str(err))
    n = steps if steps is not None else spec.default_steps
    if n <= 0:
        fail(f"--steps: got {n}; expected a positive number")
    start = time.perf_counter()
    try:
        data = _generate(spec, n, seed, action_noise, store if train_behaviour else None)
        elapsed = time.perf_counter() - start
        write_atomic(data, out, {"task": spec.name, "recipe": spec.data_recipe or spec.name,
                                 "source": f"opal-pipe datasets build {task} --steps {n} --seed {seed} "
                                           f"--action-noise {action_noise}"})
    except DatasetError as err:
        fail(str(err))
    typer.echo(f"{out}: {_summary(data)} ({len(data) / max(elapsed, 1e-9):,.0f} transitions/s)")


def _generate(spec, steps: int, seed: int, action_noise: float, train_store: Optional[Path]) -> TransitionDataset:
    """The task's generator, or, for a D4RL-style level with a `train_store`, the data of the
    behaviour stage run in that store (trained or resumed first unless shipped)."""
    from opal_pipeline.data import behaviour_library

    level = behaviour_library.dataset_level(spec.name)
    if train_store is None or level is None or not behaviour_library.missing(*level, behaviour_library.shipped_folder(level[0])):
        return spec.generate(steps, seed, action_noise)
    from opal_pipeline.orchestration.behaviour_runs import train_in_store

    folder = train_in_store(level[0], train_store, log=typer.echo)
    return behaviour_library.build(level[0], level[1], steps, seed, folder)


def ingest(
    path: Path = typer.Argument(..., help="a Minari dataset folder or a D4RL .hdf5 file"),
    out: Path = typer.Option(..., "--out", help="Parquet file to write (use it as dataset.path)"),
    task: Optional[str] = typer.Option(None, "--task", help="the task the data is for (a built-in name); "
                                       "default: the Minari env_spec's gymnasium id as an inline task"),
) -> None:
    """Convert a Minari folder or a D4RL HDF5 file to an opal-pipe Parquet dataset that records
    its task, recipe and source (so `audit FILE` and `dataset.path` need no task)."""
    from opal_pipeline.data.loading import file_task
    from opal_pipeline.data.tasks import TASKS

    if task is not None and task not in TASKS:
        fail(f"--task: unknown task '{task}'; expected one of {', '.join(sorted(TASKS))}")
    try:
        data = load_any(path)
        recorded = task if task is not None else file_task(path)
        write_atomic(data, out, provenance_of(path, recorded, task and (TASKS[task].data_recipe or task)))
    except DatasetError as err:
        fail(str(err))
    typer.echo(f"{out}: {_summary(data)}")


def register(app: typer.Typer) -> None:
    """Add `datasets list`, `datasets build` and `ingest` to `app`."""
    datasets = typer.Typer(add_completion=False, no_args_is_help=True,
                           help="the task registry: list tasks, build a task's dataset")
    datasets.command("list")(list_datasets)
    datasets.command("build")(build_dataset)
    app.add_typer(datasets, name="datasets")
    app.command("ingest")(ingest)
