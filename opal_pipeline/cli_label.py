"""`opal-pipe label WORKFLOW`: the CLI glue for the human labeler (opal_pipeline.labeling).

Without options it attaches to the labeler of a running sweep on the same store: it reads
the address the labeler wrote to ``STORE/labels/server.json``, checks that it answers, and
prints it (``--open`` also opens it in a browser).  With ``--offline`` it labels the sweep's
saved query pools with no sweep running: it builds the missing dataset and query-pool stages,
serves the first batch every human-labelled reward stage will ask (plus ``--extra N`` more
pool pairs each), and exits when they are answered; the sweep then replays those answers.
``--annotator B --same-queries-as A`` serves B every pair A answered (under the workflow's
instruction) and prints how far they agree (percent and Cohen's kappa).

``opal-pipe labels export WORKFLOW --out FILE`` writes every label the workflow's reward
stages used, with who gave it, when, in which order it was shown and how fast.
"""

from __future__ import annotations

import json
import os
import threading
import urllib.request
from pathlib import Path
from typing import List, Optional

import typer

from opal_pipeline.cli_common import fail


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
        host = "127.0.0.1" if state.get("host") in ("0.0.0.0", "::", "") else state["host"]  # this machine
        token = state["url"].partition("?")[2]  # the address may carry ?token=...
        probe = f"http://{host}:{state['port']}/api/progress" + (f"?{token}" if token else "")
        with urllib.request.urlopen(probe, timeout=5) as response:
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
    register_labels(app)

    @app.command()
    def label(
        workflow: Path = typer.Argument(..., help="workflow YAML (labeler: human)"),
        store: Path = typer.Option(Path("stores"), "--store", help="artifact store folder of the sweep"),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="override a workflow key (repeatable)"),
        offline: bool = typer.Option(False, "--offline", help="label the saved query pools; no sweep running"),
        extra: int = typer.Option(0, "--extra", help="offline: also this many further pool pairs per stage"),
        port: Optional[int] = typer.Option(None, "--port", help="offline: the page's port (default: labeling.port)"),
        open_browser: bool = typer.Option(False, "--open", help="open the page in a browser"),
        annotator: Optional[str] = typer.Option(None, "--annotator", help="who answers (labeling.annotator)"),
        same_as: Optional[str] = typer.Option(None, "--same-queries-as",
                                              help="answer every pair this annotator answered, then print agreement"),
    ) -> None:
        """Attach to a running sweep's human labeler (print its address), or label offline."""
        from opal_pipeline.config.workflow import load_sweep
        from opal_pipeline.config.yaml_source import ConfigError

        overrides = list(set_ or []) + ([f"labeling.annotator={annotator}"] if annotator is not None else [])
        try:
            sweep = load_sweep(workflow, overrides)
        except ConfigError as err:
            fail(str(err))
        if same_as is not None:
            _label_same_as(sweep, store, same_as, sweep.labeling.port if port is None else port, open_browser)
            return
        if not offline:
            found = running_labeler(store)
            if found is None:
                fail(f"no labeler is running for the store {store.resolve()}: start the sweep "
                      f"(labeler: human), or label its query pools now with --offline", code=1)
            url, progress = found
            typer.echo(f"labeler: {url}\n{_describe(progress)}")
            if open_browser:
                import webbrowser

                webbrowser.open(url)
            return
        _label_offline(sweep, store, extra, sweep.labeling.port if port is None else port, open_browser)


def _service(sweep, root: Path, port: int):
    from opal_pipeline.labeling.service import HumanLabelerService

    return HumanLabelerService(root, port=port, instruction=sweep.instruction, host=sweep.labeling.host,
                               undo_seconds=sweep.labeling.undo_seconds, annotator=sweep.labeling.annotator,
                               learn_from=sweep.labeling.learn_from, announce=lambda message: None)


def _serve(service, jobs: list, open_browser: bool, headline: str) -> bool:
    """Answer `jobs` ([(stage name, dataset path, queries, context)]) on the page until done or
    Ctrl-C; False when interrupted. Errors of a job are raised as one typer failure."""
    errors: list[str] = []

    def work(name, dataset_path, queries, context) -> None:
        try:
            service.label(dataset_path, queries, context)
        except Exception as err:  # reported below
            errors.append(f"{name}: {err}")

    threads = [threading.Thread(target=work, args=job, daemon=True) for job in jobs]
    interrupted = False
    try:
        url = service.start()
        typer.echo(f"{headline}: {url}  Ctrl-C stops, every answer given so far is kept")
        if open_browser:
            import webbrowser

            webbrowser.open(url)
        for thread in threads:
            thread.start()
        for thread in threads:
            while thread.is_alive():
                thread.join(0.5)
        progress = service.progress()
        typer.echo(f"done: {progress['answered_this_session']} answered now, {progress['replayed']} already saved")
    except KeyboardInterrupt:
        interrupted = True
        typer.echo("\nstopped; the answers given so far are saved")
    finally:
        service.close()
    if errors and not interrupted:
        fail("; ".join(errors), code=1)
    return not interrupted


def _label_same_as(sweep, store: Path, other: str, port: int, open_browser: bool) -> None:
    """Serve `sweep.labeling.annotator` every pair `other` answered, then print agreement."""
    from opal_pipeline.labeling.answers import AnswerStore
    from opal_pipeline.labeling.service import ANSWERS_FILE, labels_dir
    from opal_pipeline.orchestration.labeler_service import pair_agreement
    from opal_pipeline.preference.labelers import Query

    me = sweep.labeling.annotator
    if me == other:
        fail(f"--same-queries-as {other!r}: that is the annotator answering (set --annotator to someone else)")
    path = labels_dir(store) / ANSWERS_FILE
    answers = AnswerStore(path).all(other, sweep.instruction) if path.is_file() else []
    answers = [a for a in answers if Path(a.dataset_path).is_file()]
    if not answers:
        fail(f"annotator {other!r} has no saved answer in {store.resolve()} under this workflow's instruction", 1)
    by_dataset: dict[tuple[str, str], list] = {}
    for a in answers:
        by_dataset.setdefault((a.dataset_path, a.task), []).append(
            Query(a.pair_id, a.left_start, a.right_start, a.length, a.round))
    jobs = [(f"{task or 'data'}", dataset, queries, {"stage": f"same-as-{other}", "total": len(queries),
                                                      "task": task}) for (dataset, task), queries in by_dataset.items()]
    if _serve(_service(sweep, store, port), jobs, open_browser,
              f"labeler ({me or 'anonymous'}, the {len(answers)} pairs {other} answered)"):
        typer.echo(f"agreement: {pair_agreement(store, other, me, sweep.instruction).describe(other, me)}")


def _label_offline(sweep, store: Path, extra: int, port: int, open_browser: bool) -> None:
    from opal_pipeline.data.snippets import QueryPool
    from opal_pipeline.labeling.offline import extra_queries, initial_queries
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
                fail(f"{node.stage} {node.label} failed: {outcome.error.strip().splitlines()[0]}", code=1)
    jobs = []
    for node in rewards:
        dataset = artifacts.open(ROLE_STAGE["dataset"], node.inputs["dataset"])
        pool_artifact = artifacts.open(ROLE_STAGE["pool"], node.inputs["pool"])
        pool = QueryPool.read(pool_artifact.path)
        first = initial_queries(pool, int(node.params.initial_pairs), node.seed)
        jobs.append((node, str(dataset.file(DATASET_FILE)), first + extra_queries(pool, first, extra)))

    service = _service(sweep, artifacts.root, port)
    total = sum(len(q) for _, _, q in jobs)
    work = [(node.label, dataset_path, queries, {**query_context(node.params), "total": len(queries)})
            for node, dataset_path, queries in jobs]
    _serve(service, work, open_browser, f"labeler (offline, {total} pairs from {len(jobs)} reward stage(s))")


def export_rows(sweep, store: Path, stage_filter: str | None = None) -> list[dict]:
    """Every label the sweep's finished reward stages used, with its audit trail: the stage,
    round, pair, label, annotator; for a person's answers also when (answered_at), the order
    shown (shown_left_start, shown_right_start) and the response time."""
    import pyarrow.parquet as pq

    from opal_pipeline.labeling.answers import AnswerStore
    from opal_pipeline.labeling.service import ANSWERS_FILE, labels_dir
    from opal_pipeline.labeling.views import dataset_identity
    from opal_pipeline.orchestration.dag import build_dag
    from opal_pipeline.orchestration.execute import ROLE_STAGE
    from opal_pipeline.stages.dataset import DATASET_FILE
    from opal_pipeline.stages.reward import LABELS_FILE
    from opal_pipeline.store.artifact_store import ArtifactStore

    artifacts = ArtifactStore(store)
    answers_path = labels_dir(artifacts.root) / ANSWERS_FILE
    answers = AnswerStore(answers_path) if answers_path.is_file() else None
    rows: list[dict] = []
    for node in build_dag(sweep).nodes.values():
        if node.stage != "reward" or (stage_filter and stage_filter not in node.label):
            continue
        found = artifacts.open("reward", node.key)
        if found is None:
            continue
        dataset = artifacts.open(ROLE_STAGE["dataset"], node.inputs["dataset"]).file(DATASET_FILE)
        length, sha = _snippet_length(artifacts, node), dataset_identity(dataset)[0]
        for r in pq.read_table(found.path / LABELS_FILE).to_pylist():
            rows.append(_audit_row(node, r, length, sha, answers))
    if answers is not None:
        answers.close()
    return rows


def _labelled_by(params) -> str:
    """Who gave a reward stage's labels (its RewardParams), as the export names them."""
    if params.labeler == "human":
        return f"majority({','.join(params.learn_from)})" if params.learn_from else params.annotator
    noise = params.oracle or {}
    defaults = {"beta": None, "mistake": 0.0, "skip": None, "equal": 0.0, "gamma": 1.0}
    changed = [f"{k}={v}" for k, v in noise.items() if k in defaults and v != defaults[k]]
    return f"oracle({','.join(changed)})" if changed else params.labeler


def _audit_row(node, r: dict, length: int, dataset_sha: str, answers) -> dict:
    """One exported label; a person's saved answer adds when, in which order, and how fast."""
    import math

    from opal_pipeline.labeling.answers import pair_hash

    p = node.params
    label = None if r["label"] is None or math.isnan(r["label"]) else float(r["label"])
    row = {"stage": node.label, "round": r["round"], "pair_id": r["pair_id"], "left_start": r["left_start"],
           "right_start": r["right_start"], "length": length, "label": label, "annotator": _labelled_by(p),
           "answered_at": None, "shown_left_start": r["left_start"], "shown_right_start": r["right_start"],
           "response_s": None}
    if answers is None or p.labeler != "human" or p.learn_from:
        return row
    saved = answers.get(pair_hash(dataset_sha, r["left_start"], r["right_start"], length), p.annotator,
                        p.instruction)
    if saved is not None:
        shown = (saved.right_start, saved.left_start) if saved.swapped else (saved.left_start, saved.right_start)
        row.update(answered_at=saved.answered_at, response_s=saved.response_s, shown_left_start=shown[0],
                   shown_right_start=shown[1])
    return row


def _snippet_length(artifacts, node) -> int:
    """The snippet length a reward stage learned from: its labels file's, or its query pool's."""
    from opal_pipeline.data.snippets import QueryPool
    from opal_pipeline.data.labels_file import read_labels
    from opal_pipeline.orchestration.execute import ROLE_STAGE

    if node.params.labels_path:
        return read_labels(node.params.labels_path, node.params.labels["annotator"]).length
    return QueryPool.read(artifacts.open(ROLE_STAGE["pool"], node.inputs["pool"]).path).length


def register_labels(app: typer.Typer) -> None:
    labels_app = typer.Typer(help="preference labels in and out (labels.path imports them)", no_args_is_help=True)
    app.add_typer(labels_app, name="labels")

    @labels_app.command("export")
    def export(
        workflow: Path = typer.Argument(..., help="workflow YAML whose reward stages ran"),
        out: Path = typer.Option(..., "--out", help="file to write"),
        fmt: str = typer.Option("csv", "--format", help="csv, parquet or uni-rlhf (JSON)"),
        store: Path = typer.Option(Path("stores"), "--store", help="artifact store folder of the sweep"),
        set_: Optional[List[str]] = typer.Option(None, "--set", help="override a workflow key (repeatable)"),
        stage: Optional[str] = typer.Option(None, "--stage", help="only reward stages whose label contains this, "
                                                                   "e.g. umaze/random/seed0"),
    ) -> None:
        """Write every label the workflow's finished reward stages used."""
        from opal_pipeline.config.workflow import load_sweep
        from opal_pipeline.config.yaml_source import ConfigError
        from opal_pipeline.data.labels_file import FORMATS, write_labels

        if fmt not in FORMATS:
            fail(f"--format {fmt}: expected one of {', '.join(FORMATS)}")
        try:
            sweep = load_sweep(workflow, set_ or [])
        except ConfigError as err:
            fail(str(err))
        rows = export_rows(sweep, store, stage)
        if not rows:
            fail(f"no finished reward stage of {workflow} in {store.resolve()}"
                  f"{f' matching {stage!r}' if stage else ''}: run the sweep first", code=1)
        write_labels(rows, out, fmt)
        stages = len({r["stage"] for r in rows})
        typer.echo(f"wrote {len(rows)} labels from {stages} reward stage(s) to {out}")
