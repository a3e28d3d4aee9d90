"""`opal-pipe results export|build`: the committed per-cell results behind docs/results/.

    opal-pipe results export WORKFLOW --part table2-umaze [--store stores] [--command "..."] [--wall-time S]
    opal-pipe results build [--data docs/results/data] [--out docs/results]
    opal-pipe results behaviour [--out docs/behaviour/README.md]

`export` reads the finished cells of a sweep from the store (nothing is run) and writes
`<data>/<part>.csv` plus its provenance `<data>/<part>.meta.json`; exporting a part again
replaces both. `build` rebuilds every table and figure from all parts. `behaviour` writes the
page of the shipped SAC behaviour levels from their provenance files.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import List, Optional

import typer

from opal_pipeline.cli_common import SET_OPTION, STORE_OPTION, fail
from opal_pipeline.cli_report import resolve_sweep
from opal_pipeline.config.yaml_source import ConfigError

DATA_OPTION = typer.Option(Path("docs/results/data"), "--data", help="folder of the per-part CSV files")
results_app = typer.Typer(help="Per-cell results committed under docs/results/data, and the tables built from them.",
                          no_args_is_help=True)


@results_app.command("export")
def export(
    target: str = typer.Argument(..., metavar="WORKFLOW", help="workflow YAML or workflow name"),
    part: str = typer.Option(..., "--part", help="name of this part, e.g. table2-umaze (its CSV file stem)"),
    store: Path = STORE_OPTION,
    data: Path = DATA_OPTION,
    set_: Optional[List[str]] = SET_OPTION,
    variant: Optional[str] = typer.Option(None, help="scale label shared by rows normalized together "
                                                     "(default: protocol, data size, updates, buffer)"),
    command: Optional[str] = typer.Option(None, help="the command that ran the sweep (recorded as provenance)"),
    wall_time: Optional[float] = typer.Option(None, "--wall-time", help="the sweep's wall time in seconds"),
    commit: Optional[str] = typer.Option(None, help="the commit that ran the sweep (default: each policy's "
                                                    "recorded made_by, else this checkout's)"),
    rewards_only: bool = typer.Option(False, "--rewards-only", help="only the learned-reward cells (an "
                                                                     "--until reward part: Table 3 rows)"),
) -> None:
    """Write the finished cells of a sweep as `<data>/<part>.csv` (+ `.meta.json`)."""
    from opal_pipeline.data.behaviour_library import data_tags
    from opal_pipeline.reporting.collect import collect
    from opal_pipeline.tracking.mlflow_tracker import default_tracking_uri
    from opal_pipeline.reporting.results_data import ResultsDataError, cpu_model, rows_from_results, write_part
    from opal_pipeline.store.provenance import commit_label

    if not (store / "artifacts").is_dir():
        fail(f"{store}: no artifact store here (run `opal-pipe sweep` first, or pass --store)")
    try:
        sweep = resolve_sweep(target, set_ or [], default_tracking_uri(store))
    except ConfigError as err:
        fail(str(err))
    results = collect(sweep, store)
    cpu = cpu_model()
    rows = rows_from_results(results, part, variant, commit, cpu)
    if rewards_only:
        rows = [r for r in rows if r.reward_key]
    try:
        path = write_part(rows, data, part)
    except ResultsDataError as err:
        fail(str(err))
    compute = sum(float(a.manifest.get("wall_s", 0.0)) for a in _distinct_artifacts(results))
    meta = {"part": part, "workflow": target, "overrides": set_ or [], "command": command or "not recorded",
            "wall_time_s": wall_time, "compute_time_s": compute, "cpu": cpu,
            "commit": ", ".join(sorted({row.commit for row in rows})) or commit or commit_label(),
            "exported_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "status": ("reward models only" if rewards_only else "complete" if results.complete
                       else f"partial: {len(results.incomplete())} cells missing"),
            "cells": len(rows), "behaviour_data": data_tags(row.task for row in rows)}
    (data / f"{part}.meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    typer.echo(f"{len(rows)} cells of {len(results.cells)} written to {path} ({meta['status']})")


def _distinct_artifacts(results):
    seen = {}
    for cell in results.cells:
        for art in [*cell.artifacts.values(), cell.random_eval]:
            if art is not None:
                seen[art.key] = art
    return seen.values()


@results_app.command("build")
def build(
    data: Path = DATA_OPTION,
    out: Path = typer.Option(Path("docs/results"), "--out", help="folder for index.md, tables/ and figures/"),
    threshold: float = typer.Option(25.0, help="Table 1: degradation % above which reward learning matters"),
) -> None:
    """Rebuild every results table and figure from the committed rows."""
    from opal_pipeline.reporting.results_data import ResultsDataError
    from opal_pipeline.reporting.results_index import build_results

    if not data.is_dir():
        fail(f"{data}: no such folder of results rows (run `opal-pipe results export` first)")
    try:
        result = build_results(data, out, threshold)
    except (ResultsDataError, ValueError) as err:
        fail(str(err))
    typer.echo(f"{len(result.tables)} tables and {len(result.figures)} figures from {len(result.parts)} parts "
               f"written under {out}/ (index.md)")


@results_app.command("behaviour")
def behaviour(
    out: Path = typer.Option(Path("docs/behaviour/README.md"), "--out", help="the page to write"),
) -> None:
    """Write the behaviour-policy page from the shipped level folders' provenance."""
    from opal_pipeline.reporting.behaviour_summary import behaviour_summary
    from opal_pipeline.store.atomic import atomic_output

    with atomic_output(out) as tmp:
        tmp.write_text(behaviour_summary())
    typer.echo(f"{out} written from opal_pipeline/data/behaviour_policies/")


def register(app: typer.Typer) -> None:
    """Add `results export|build` to `app`."""
    app.add_typer(results_app, name="results")
