"""`opal-pipe label WORKFLOW`: the CLI glue for the human labeler (opal_pipeline.labeling).

Without options it attaches to the labeler of a running sweep on the same store: it reads
the address the labeler wrote to ``STORE/labels/server.json``, checks that it answers, and
prints it (``--open`` also opens it in a browser).  With ``--offline`` it labels the sweep's
saved query pools with no sweep running: it builds the missing dataset and query-pool stages,
serves the first batch every human-labelled reward stage will ask (plus ``--extra N`` more
pool pairs each), and exits when they are answered; the sweep then replays those answers.
"""

from __future__ import annotations

import json
import os
import threading
import urllib.request
from pathlib import Path
from typing import List, Optional

import typer


def _fail(message: str, code: int = 2) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def running_labeler(store: Path) -> tuple[str, dict] | None:
    """(url, progress) of the labeler serving `store`, or None when none answers."""
    from opal_pipeline.labeling.service import read_state

    state = read_state(store)
    if not state or not _alive(int(state.get("pid", -1))):
        return None
    try:
        with urllib.request.urlopen(state["url"] + "api/progress", timeout=5) as response:
            return state["url"], json.loads(response.read())
    except (OSError, ValueError):
        return None


def _describe(progress: dict) -> str:
    lines = [f"{progress['open']} pairs open, {progress['answered_this_session']} answered in this run, "
             f"{progress['saved_total']} saved in the store"]
    for stage in progress["stages"]:
        total = f" of {stage['total']}" if stage["total"] else ""
        lines.append(f"  {stage['stage']}: {stage['asked']}{total} asked, round {stage['round']}")
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    @app.command()
    def label(
        workflow: Path = typer.Argument(..., help="workflow YAML (labeler: human)"),
        store: Path = typer.Option(Path("stores"), "--store", help="artifact store folder of the sweep"),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="override a workflow key (repeatable)"),
        offline: bool = typer.Option(False, "--offline", help="label the saved query pools; no sweep running"),
        extra: int = typer.Option(0, "--extra", help="offline: also this many further pool pairs per stage"),
        port: Optional[int] = typer.Option(None, "--port", help="offline: the page's port (default: labeling.port)"),
        open_browser: bool = typer.Option(False, "--open", help="open the page in a browser"),
    ) -> None:
        """Attach to a running sweep's human labeler (print its address), or label offline."""
        from opal_pipeline.config.workflow import load_sweep
        from opal_pipeline.config.yaml_source import ConfigError

        try:
            sweep = load_sweep(workflow, set_ or [])
        except ConfigError as err:
            _fail(str(err))
        if not offline:
            found = running_labeler(store)
            if found is None:
                _fail(f"no labeler is running for the store {store.resolve()}: start the sweep "
                      f"(labeler: human), or label its query pools now with --offline", code=1)
            url, progress = found
            typer.echo(f"labeler: {url}\n{_describe(progress)}")
            if open_browser:
                import webbrowser

                webbrowser.open(url)
            return
        _label_offline(sweep, store, extra, sweep.labeling.port if port is None else port, open_browser)


def _label_offline(sweep, store: Path, extra: int, port: int, open_browser: bool) -> None:
    from opal_pipeline.data.snippets import QueryPool
    from opal_pipeline.labeling.offline import extra_queries, initial_queries
    from opal_pipeline.labeling.service import HumanLabelerService
    from opal_pipeline.orchestration.dag import build_dag
    from opal_pipeline.orchestration.execute import ROLE_STAGE, execute_node
    from opal_pipeline.orchestration.labeler_service import query_context
    from opal_pipeline.stages.dataset import DATASET_FILE
    from opal_pipeline.store.artifact_store import ArtifactStore

    if sweep.labeler != "human":
        typer.secho(f"note: {sweep.source} uses labeler '{sweep.labeler}'; answers given here are used "
                    f"only when it runs with labeler: human", fg=typer.colors.YELLOW, err=True)
    store.mkdir(parents=True, exist_ok=True)
    artifacts = ArtifactStore(store)
    dag = build_dag(sweep)
    rewards = [n for n in dag.nodes.values() if n.stage == "reward" and not artifacts.exists("reward", n.key)]
    if not rewards:
        typer.echo("every reward stage of this workflow is done; nothing to label")
        return
    needed = set()
    for node in rewards:
        needed |= dag.upstream(node.key)
    for key, node in dag.nodes.items():  # topological order
        if key in needed and not artifacts.exists(node.stage, key):
            typer.echo(f"building {node.stage} {node.label}")
            outcome = execute_node(str(artifacts.root), node)
            if outcome.status == "failed":
                _fail(f"{node.stage} {node.label} failed: {outcome.error.strip().splitlines()[0]}", code=1)
    jobs = []
    for node in rewards:
        dataset = artifacts.open(ROLE_STAGE["dataset"], node.inputs["dataset"])
        pool_artifact = artifacts.open(ROLE_STAGE["pool"], node.inputs["pool"])
        pool = QueryPool.read(pool_artifact.path)
        first = initial_queries(pool, int(node.params["initial_pairs"]), node.seed)
        jobs.append((node, str(dataset.file(DATASET_FILE)), first + extra_queries(pool, first, extra)))

    service = HumanLabelerService(artifacts.root, port=port, instruction=sweep.instruction,
                                  undo_seconds=sweep.labeling.undo_seconds, announce=lambda message: None)
    errors: list[str] = []
    interrupted = False

    def work(node, dataset_path, queries) -> None:
        try:
            service.label(dataset_path, queries, {**query_context(node.params), "total": len(queries)})
        except Exception as err:  # reported below
            errors.append(f"{node.label}: {err}")

    threads = [threading.Thread(target=work, args=job, daemon=True) for job in jobs]
    try:
        url = service.start()
        total = sum(len(q) for _, _, q in jobs)
        typer.echo(f"labeler (offline): {url}  {total} pairs from {len(jobs)} reward stage(s); Ctrl-C stops, "
                   f"every answer given so far is kept")
        if open_browser:
            import webbrowser

            webbrowser.open(url)
        for thread in threads:
            thread.start()
        for thread in threads:
            while thread.is_alive():
                thread.join(0.5)
        progress = service.progress()
        typer.echo(f"done: {progress['answered_this_session']} answered now, {progress['replayed']} already saved; "
                   f"the sweep will replay them")
    except KeyboardInterrupt:
        interrupted = True
        typer.echo("\nstopped; the answers given so far are saved")
    finally:
        service.close()
    if errors and not interrupted:
        _fail("; ".join(errors), code=1)
