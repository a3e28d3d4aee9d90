"""The `opal-pipe` command line: glue from the user to orchestration; no science here."""

from __future__ import annotations

import os
import sys
from enum import Enum
from pathlib import Path
from typing import List, Optional

import typer

from opal_pipeline.cli_common import SET_OPTION, STORE_OPTION, STORE_URI_OPTION, TRACKING_OPTION, fail
from opal_pipeline.config.yaml_source import ConfigError
from opal_pipeline.data.schema import DatasetError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="OPAL: offline preference-based apprenticeship learning as a resumable Ray DAG.")


def _load(workflow: Path, overrides: Optional[List[str]]):
    from opal_pipeline.config.workflow import load_sweep

    try:
        return load_sweep(workflow, overrides or [])
    except ConfigError as err:
        fail(str(err))


class ExecutorKind(str, Enum):
    """Where stages run: Ray tasks in parallel, or one at a time in this process."""

    ray = "ray"
    serial = "serial"


class StageName(str, Enum):
    """The stages in DAG order (tests/test_cli.py checks this list against stages/registry.py,
    which is not imported here so that `--help` stays quick)."""

    transitions = "transitions"
    dataset = "dataset"
    query_pool = "query_pool"
    reward = "reward"
    relabel = "relabel"
    policy = "policy"
    evaluate = "evaluate"


def _version(value: bool) -> None:
    if value:
        from opal_pipeline.store.provenance import package_version

        typer.echo(f"opal-pipe {package_version()}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print opal-pipe's version and exit")) -> None:
    """OPAL: offline preference-based apprenticeship learning as a resumable Ray DAG."""


EXECUTOR_OPTION = typer.Option(ExecutorKind.ray, help="ray: stages in parallel as Ray tasks; serial: in-process")
ADDRESS_OPTION = typer.Option(None, help="an existing Ray cluster (auto, host:port, ray://...)")
NO_TRACKING_OPTION = typer.Option(False, "--no-tracking", help="do not log to MLflow")


@app.command()
def sweep(
    workflow: Path = typer.Argument(..., help="workflow YAML, e.g. workflows/quickstart.yaml"),
    store: str = STORE_URI_OPTION,
    tracking_uri: Optional[str] = TRACKING_OPTION,
    set_: Optional[List[str]] = SET_OPTION,
    executor: ExecutorKind = EXECUTOR_OPTION,
    address: Optional[str] = ADDRESS_OPTION,
    no_tracking: bool = NO_TRACKING_OPTION,
    until: Optional[StageName] = typer.Option(None, help="stop after this stage, e.g. reward (no policies)"),
) -> None:
    """Run (or resume) every cell of a workflow; finished stages come from the store."""
    _run(_load(workflow, set_), store, tracking_uri, executor.value, address, no_tracking,
         until=until.value if until else None, overrides=set_ or [], workflow=workflow)


@app.command()
def audit(
    dataset: str = typer.Argument(..., help="a task name, or a dataset file (Parquet, Minari folder, D4RL HDF5)"),
    task: Optional[str] = typer.Option(None, help="the task whose env evaluates a dataset file"),
    algorithms: str = typer.Option("awr", help="comma-separated offline RL algorithms"),
    seeds: str = typer.Option("0,1,2", help="comma-separated seeds"),
    threshold: float = typer.Option(25.0, help="degradation % above which reward learning matters"),
    store: str = STORE_URI_OPTION,
    tracking_uri: Optional[str] = TRACKING_OPTION,
    set_: Optional[List[str]] = SET_OPTION,
    executor: ExecutorKind = EXECUTOR_OPTION,
    address: Optional[str] = ADDRESS_OPTION,
    no_tracking: bool = NO_TRACKING_OPTION,
) -> None:
    """Does this dataset need a learned reward? Offline RL on GT vs average vs zero reward
    (the paper's Table 1) and the degradation %."""
    from opal_pipeline.config.workflow import sweep_from_mapping
    from opal_pipeline.data.tasks import TASKS

    from opal_pipeline.data.loading import file_task

    is_task = dataset in TASKS
    if not is_task and not Path(dataset).exists():
        fail(f"{dataset}: no such file or folder")
    task_name = dataset if is_task else task
    if task_name is None:
        try:
            task_name = file_task(dataset)  # what `datasets build` / `ingest` recorded, or Minari's env_spec
        except DatasetError as err:
            fail(str(err))
    if task_name is None:
        fail(f"'{dataset}' is not a task name ({', '.join(sorted(TASKS))}) and records no task; for a dataset "
              f"file, name the task whose environment evaluates it with --task")
    try:
        mapping = {"name": f"audit-{Path(dataset).stem if not is_task else dataset}", "tasks": [task_name],
                   "methods": [], "baselines": ["gt", "avg", "zero"],
                   "algorithms": [a.strip() for a in algorithms.split(",") if a.strip()],
                   "seeds": [int(s) for s in seeds.split(",") if s.strip()]}
    except ValueError:
        fail(f"--seeds: got '{seeds}'; expected comma-separated integers, e.g. 0,1,2")
    if not is_task:
        mapping["dataset"] = {"path": str(Path(dataset).resolve())}
    try:
        config = sweep_from_mapping(mapping, Path(f"<audit {dataset}>"), set_ or [])
    except ConfigError as err:
        fail(str(err))
    _run(config, store, tracking_uri, executor.value, address, no_tracking, threshold=threshold, overrides=set_ or [])


def _view():
    """A live rich panel on a terminal; plain lines (the running stages every 30 s) otherwise."""
    from opal_pipeline.orchestration.progress import PlainView, RichView

    return RichView() if sys.stdout.isatty() else PlainView(typer.echo)


def _hint(config, store: str | Path, workflow: Optional[Path], tracked: bool, remote_store: bool) -> None:
    """Where the results are and what to run next."""
    source = workflow or config.source
    store_arg = f" --store {store}" if str(store) != "stores" else ""
    typer.echo(f"\nresults: the store {store}" + (" and MLflow" if tracked else ""))
    typer.echo(f"  opal-pipe report {source}{store_arg}    tables, curves and figures into a folder")
    if tracked and not remote_store:
        typer.echo(f"  opal-pipe ui{store_arg}    browse the runs in MLflow (http://127.0.0.1:5000)")
    typer.echo(f"  opal-pipe status {source}{store_arg}    what is done, what is missing, what failed")


def _run(config, store: str | Path, tracking_uri: Optional[str], executor: str, address: Optional[str],
         no_tracking: bool, threshold: float = 25.0, until: Optional[str] = None,
         overrides: List[str] | None = None, workflow: Optional[Path] = None):
    from opal_pipeline.orchestration.sweep_runner import run_sweep
    from opal_pipeline.tracking.base import NullTracker

    from opal_pipeline.store.filesystems import is_uri

    remote_store = is_uri(str(store))
    if remote_store and not (tracking_uri or no_tracking):
        fail(f"--store {store}: a store URI needs --tracking-uri (an MLflow server, e.g. http://HOST:5000) "
              f"or --no-tracking; the default SQLite database lives in a local store folder")
    if not remote_store:
        store = Path(store)
        store.mkdir(parents=True, exist_ok=True)
    tracker = NullTracker()
    if not no_tracking:
        from opal_pipeline.tracking.mlflow_tracker import MlflowTracker, default_tracking_uri

        uri = tracking_uri or default_tracking_uri(store)
        # A tracking server stores run artifacts itself (`mlflow server --serve-artifacts`).
        served = uri.startswith(("http://", "https://")) or remote_store
        from opal_pipeline.store.filesystems import default_cache_dir
        from opal_pipeline.tracking.journal import JournaledTracker

        artifact_root = None if served else store / "mlruns"
        # Records queue in a journal in the store while the server is away (tracking/journal.py).
        tracker = JournaledTracker(lambda: MlflowTracker(uri, config.name, artifact_root=artifact_root),
                                   default_cache_dir(str(store)) if remote_store else store, uri, typer.echo)
        typer.echo(f"tracking: {uri} (experiment '{config.name}')")
    typer.echo(f"sweep '{config.name}': {len(config.experiments())} cells; store {store if remote_store else store.resolve()}")
    try:
        result = run_sweep(config, str(store), tracker, executor=executor, address=address,
                           degradation_threshold=threshold, until=until, overrides=overrides or [], view=_view())
    except DatasetError as err:
        fail(str(err))
    typer.echo("")
    typer.echo(f"normalized score (GT-reward {', '.join(config.algorithms)} = 100, random policy = 0), mean ± std over seeds:")
    typer.echo(result.table)
    if result.curve_table:
        typer.echo("\nlearning curve (policies on the reward of an earlier round, reward.policy_rounds; "
                   "normalized, mean ± std over seeds):")
        typer.echo(result.curve_table)
    if result.degradation_table:
        typer.echo(f"\nreward sensitivity (Table 1 layout: raw returns, mean over seeds; "
                   f"suited to reward learning above {threshold:g}% degradation):")
        typer.echo(result.degradation_table)
    typer.echo(f"\n{result.count('computed')} computed, {result.count('cached')} cached, "
               f"{result.count('failed')} failed, {result.count('skipped')} skipped in {result.wall_s:.1f} s")
    for key, path in result.failures.items():
        typer.echo(f"failed: {result.dag.nodes[key].stage} {result.dag.nodes[key].label}: {path}")
    for label in result.constant_rewards:
        typer.echo(f"warning: the learned reward of {label} is constant over every transition: its policies "
                   f"trained on no reward signal (a dead ReLU dropout head does this; see "
                   f"docs/results/analysis/relu-head-zero-rewards.md)")
    _hint(config, store, workflow, not no_tracking, remote_store)
    if not result.ok:
        raise typer.Exit(1)
    return result


@app.command()
def status(
    workflow: Path = typer.Argument(..., help="workflow YAML"),
    store: str = STORE_URI_OPTION,
    set_: Optional[List[str]] = SET_OPTION,
) -> None:
    """Show which stages of a workflow are done (in the store) and which are missing; a done
    stage made by other code than this checkout's says which (it is still reused: its key matches);
    a missing policy with a training checkpoint says the update a rerun goes on from."""
    from opal_pipeline.orchestration.dag import build_dag
    from opal_pipeline.stages.policy import resumable_update, trainer_updates
    from opal_pipeline.store.artifact_store import ArtifactStore
    from opal_pipeline.store.provenance import older_than_this

    config = _load(workflow, set_)
    dag = build_dag(config)
    artifacts = ArtifactStore(store)
    done = older = 0
    for node in dag.nodes.values():
        found = artifacts.open(node.stage, node.key, verify=False, files=["manifest.json"])
        done += found is not None
        made = older_than_this(found.manifest.get("made_by")) if found is not None else None
        older += made is not None
        resumes = (resumable_update(artifacts.root / "checkpoints", node.params, node.inputs)
                   if found is None and node.stage == "policy" else None)
        typer.echo(f"{'done   ' if found else 'missing'} {node.stage:<10} {node.label:<48} {node.key[:12]}"
                   + (f"  ({made})" if made else "")
                   + (f"  (checkpoint at update {resumes:,} of {trainer_updates(node.params):,})" if resumes else ""))
    typer.echo(f"\n{done}/{len(dag.nodes)} stages done"
               + (f"; {older} made by other code than this checkout's (reused all the same)" if older else ""))
    _print_failures(artifacts, {n.key for n in dag.nodes.values() if not artifacts.exists(n.stage, n.key)})


def _print_failures(artifacts, missing: set[str]) -> None:
    """The kept tracebacks of this workflow's stages that are still not done."""
    from opal_pipeline.store.failures import FailureLog

    failures = [f for f in FailureLog(artifacts.root).list() if f.key in missing]
    if failures:
        typer.echo(f"\n{len(failures)} failed (latest attempt; the traceback in each file):")
    for f in failures:
        typer.echo(f"  {f.stage:<10} {f.key[:12]}  {f.headline}\n             {f.path}")


@app.command()
def config(
    workflow: Path = typer.Argument(..., help="workflow YAML"),
    set_: Optional[List[str]] = SET_OPTION,
) -> None:
    """Print the resolved config of a workflow (after --set and task defaults), each key with its doc."""
    from opal_pipeline.config.describe import describe

    typer.echo("\n".join(describe(_load(workflow, set_))))


@app.command()
def ui(
    store: Path = STORE_OPTION,
    tracking_uri: Optional[str] = TRACKING_OPTION,
    host: str = typer.Option("127.0.0.1", help="interface to bind (127.0.0.1 unless you ask otherwise)"),
    port: int = typer.Option(5000, help="port"),
) -> None:
    """Start the MLflow UI on the sweep's tracking store: one worker, light and quick to start."""
    from opal_pipeline.tracking.mlflow_tracker import default_tracking_uri, seed_sqlite_database

    uri = tracking_uri or default_tracking_uri(store)
    seed_sqlite_database(uri)  # a store with no database yet: a copy, not the server's migrations
    typer.echo(f"MLflow UI on http://{host}:{port} for {uri} (Ctrl-C stops it)")
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", uri, "--host", host,
               "--port", str(port), "--workers", "1",
               "--default-artifact-root", (store / "mlruns").resolve().as_uri()]
    # Become the server (exec), so Ctrl-C or a kill reaches it and leaves no orphan behind.
    os.execve(sys.executable, command, env)


def _register_subcommands() -> None:
    from opal_pipeline import cli_datasets, cli_export, cli_label, cli_report, cli_results

    for module in (cli_datasets, cli_label, cli_report, cli_export, cli_results):
        module.register(app)


_register_subcommands()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
