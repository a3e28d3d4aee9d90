"""`opal-pipe report WORKFLOW_OR_SWEEP --out DIR`: the CLI glue for opal_pipeline.reporting.

The sweep is a workflow file, a workflow's name (`workflows/NAME.yaml`), or a sweep name
known to MLflow (its parent run's resolved config is used). The report is written under
DIR and its files are logged to the sweep's parent run.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from opal_pipeline.cli_common import SET_OPTION, STORE_OPTION, TRACKING_OPTION, fail
from opal_pipeline.config.yaml_source import ConfigError


def resolve_sweep(target: str, overrides: list[str], tracking_uri: str):
    """A SweepConfig from a workflow path, a workflow name, or a sweep name in MLflow."""
    from opal_pipeline.config.workflow import load_sweep, sweep_from_mapping

    path = Path(target)
    for candidate in (path, Path("workflows") / f"{target}.yaml"):
        if candidate.is_file():
            return load_sweep(candidate, overrides)
    from opal_pipeline.tracking.mlflow_tracker import latest_sweep_config

    resolved = latest_sweep_config(tracking_uri, target)
    if resolved is None:
        raise ConfigError(f"'{target}': no such workflow file, no workflows/{target}.yaml, and no sweep of that "
                          f"name in {tracking_uri}")
    mapping = {k: resolved[k] for k in ("name", "tasks", "methods", "baselines", "algorithms", "seeds", "labeler")}
    mapping["overrides"] = resolved["settings"]
    mapping.update({k: resolved[k] for k in ("oracle", "labels", "instruction") if k in resolved})  # keyed
    if "annotator" in resolved:
        mapping["labeling"] = {"annotator": resolved["annotator"]}
    return sweep_from_mapping(mapping, Path(f"<sweep {target} in MLflow>"), overrides)


def report(
    target: str = typer.Argument(..., metavar="WORKFLOW_OR_SWEEP",
                                 help="workflow YAML, workflow name, or a sweep name in MLflow"),
    out: Path = typer.Option(..., "--out", help="folder to write the report into"),
    store: Path = STORE_OPTION,
    tracking_uri: Optional[str] = TRACKING_OPTION,
    set_: Optional[List[str]] = SET_OPTION,
    threshold: float = typer.Option(25.0, help="Table 1: degradation % above which reward learning matters"),
    no_tracking: bool = typer.Option(False, "--no-tracking", help="do not log the report to MLflow"),
    robustness: Optional[str] = typer.Option(None, "--robustness", help="oracle mistake rates, e.g. 0,0.1,0.2: "
                                             "a table of their sweeps (--set oracle.mistake=EPS each)"),
) -> None:
    """Tables (Markdown, CSV, HTML), figures (PNG) and clips (GIF) of a sweep, from the store;
    a partly done sweep gives a partial report that marks what is missing."""
    from opal_pipeline.orchestration.sweep_runner import sweep_key
    from opal_pipeline.reporting.build import build_report
    from opal_pipeline.tracking.mlflow_tracker import default_tracking_uri, log_report

    if not (store / "artifacts").is_dir():
        fail(f"{store}: no artifact store here (run `opal-pipe sweep` first, or pass --store)")
    uri = tracking_uri or default_tracking_uri(store)
    try:
        config = resolve_sweep(target, set_ or [], uri)
    except ConfigError as err:
        fail(str(err))
    try:
        rates = tuple(float(x) for x in robustness.split(",")) if robustness else ()
    except ValueError:
        fail(f"--robustness {robustness}: expected comma-separated numbers, e.g. 0,0.1,0.2")
    result = build_report(config, store, out, threshold, log=typer.echo, overrides=set_ or [], robustness=rates)
    typer.echo("")
    typer.echo(result.tables[0].title + ":")
    typer.echo(result.tables[0].markdown())
    missing = result.results.incomplete()
    drawn = sum(1 for i in result.items if not i.missing)
    typer.echo(f"\n{len(result.files)} files in {out}/ (index.md, index.html); {drawn} figures/clips, "
               f"{len(result.items) - drawn} not drawn; {len(result.results.cells) - len(missing)}/"
               f"{len(result.results.cells)} cells complete")
    if no_tracking:
        return
    run_id = log_report(uri, config.name, sweep_key(config), out)
    if run_id is None:
        typer.echo(f"MLflow: no parent run of sweep '{config.name}' in {uri}; the report is not logged")
    else:
        typer.echo(f"MLflow: logged under artifacts 'report/' of run {run_id} ({uri})")


def register(app: typer.Typer) -> None:
    """Add `report` to `app`."""
    app.command("report")(report)
