"""MLflow adapter of the Tracker protocol: the only module that imports mlflow.
A new SQLite database is a copy of a migrated template (tracking/sqlite_template.py).

One parent run per sweep (found again by its `opal.sweep_key` tag when the sweep is
resumed) and one child run per cell (tag `opal.cell_key`). A resumed sweep reuses its
runs, so the UI shows one complete run per cell however often it was restarted; runs a
killed driver left RUNNING are first marked KILLED, then reopened.

What a person browsing the UI finds: on every run the source commit (`mlflow.source.git.commit`),
`mlflow.user` and `opal.version`; on the parent the workflow's description as its note (also
the experiment's) and the `--set` overrides; on a child the dataset as an input (digest: the
start of the dataset stage's key), the stage files the runner attaches (labels, policy
weights, figures), series that grow while a stage runs, and `opal.error` plus the traceback
file when one of its stages failed.
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Any, Callable

from opal_pipeline.tracking.base import Points, Series, flatten
from opal_pipeline.tracking.sqlite_template import seed_from_template, sqlite_file
from opal_pipeline.store.provenance import git_commit, package_version, user

BATCH = 1000  # MLflow's limit of metrics per log_batch call
DIGEST_CHARS = 36  # MLflow's dataset digest column holds 36 characters; a stage key has 64
NOTE = "mlflow.note.content"
KIND = "mlflow.experimentKind"


def _value_id(value: float) -> str:
    return "nan" if math.isnan(value) else repr(float(value))


def default_tracking_uri(store_root: Path) -> str:
    """SQLite under the store folder (MLflow's file store is deprecated)."""
    return f"sqlite:///{(Path(store_root) / 'mlflow.db').resolve()}"


def _initialise_database(tracking_uri: str) -> None:
    """Let MLflow build its schema in the (new) database at `tracking_uri`."""
    from mlflow.tracking import MlflowClient

    MlflowClient(tracking_uri=tracking_uri).search_experiments(max_results=1)


def seed_sqlite_database(tracking_uri: str) -> bool:
    """A new SQLite database at a `sqlite:///` URI whose file is missing, copied from the migrated
    template (tracking/sqlite_template.py); mlflow is imported only then. Returns whether it was."""
    target = sqlite_file(tracking_uri)
    if target is None or target.exists():
        return False
    import mlflow

    return seed_from_template(tracking_uri, mlflow.__version__, _initialise_database)


class MlflowTracker:
    def __init__(self, tracking_uri: str, experiment: str, artifact_root: Path | None = None):
        import mlflow
        from mlflow.entities import Metric, Param, RunTag
        from mlflow.tracking import MlflowClient

        self._Metric, self._Param, self._RunTag = Metric, Param, RunTag
        seed_sqlite_database(tracking_uri)
        self.client = MlflowClient(tracking_uri=tracking_uri)
        self.tracking_uri = tracking_uri
        found = self.client.get_experiment_by_name(experiment)
        if found is None:
            location = artifact_root.resolve().as_uri() if artifact_root else None
            self.experiment_id = self.client.create_experiment(experiment, artifact_location=location)
        else:
            self.experiment_id = found.experiment_id
        self.parent_id = ""
        self.cell_runs: dict[str, str] = {}
        self.logged: dict[str, dict[str, str]] = {}  # run id -> tags already set
        self.metrics_present: dict[str, dict[str, float]] = {}
        self.points_seen: dict[str, dict[str, set[tuple[int, str]]]] = {}  # run -> metric -> {(step, value)}
        self.reopened: set[str] = set()
        self.provenance: dict[str, str] = {}
        self._mlflow = mlflow
        # Metric timestamps: `tracking.journal` sets this to each record's own time, so a record
        # sent twice (its first reply lost) is the identical row, which MLflow's SQL store drops.
        self.now_ms: Callable[[], int] = lambda: int(time.time() * 1000)

    def resync(self) -> None:
        """Forget what this client believes each run holds; the next call reads it from the
        server (after a call that failed, whose request may or may not have arrived)."""
        self.logged.clear()
        self.metrics_present.clear()

    def _state(self, run_id: str) -> tuple[dict[str, str], dict[str, float]]:
        """(tags, latest metrics) of a run as last read from the server."""
        if run_id not in self.logged or run_id not in self.metrics_present:
            run = self.client.get_run(run_id)
            self.logged[run_id], self.metrics_present[run_id] = dict(run.data.tags), dict(run.data.metrics)
        return self.logged[run_id], self.metrics_present[run_id]

    # -- runs -------------------------------------------------------------------------
    def _find(self, tag: str, value: str, parent: str | None = None):
        query = f"tags.`{tag}` = '{value}'"
        if parent:
            query += f" and tags.`mlflow.parentRunId` = '{parent}'"
        runs = self.client.search_runs([self.experiment_id], query, max_results=1)
        return runs[0] if runs else None

    def _open(self, tag: str, value: str, name: str, params: dict[str, Any], parent: str | None) -> str:
        run = self._find(tag, value, parent)
        if run is None:
            tags = {tag: value}
            if parent:
                tags["mlflow.parentRunId"] = parent
            run = self.client.create_run(self.experiment_id, tags=tags, run_name=name)
            flat = list(flatten(params).items())
            for i in range(0, len(flat), 100):
                self.client.log_batch(run.info.run_id, params=[self._Param(k[:250], v[:6000]) for k, v in flat[i:i + 100]])
        else:
            if run.info.status == "RUNNING":  # left by a driver that was killed
                self._mark_killed(run)
                run = self.client.get_run(run.info.run_id)
            self.client.update_run(run.info.run_id, status="RUNNING")
            self.reopened.add(run.info.run_id)
        run_id = run.info.run_id
        self.logged[run_id] = dict(run.data.tags)
        self.metrics_present[run_id] = dict(run.data.metrics)
        return run_id

    def _distinct_name(self, name: str, sweep_key: str) -> str:
        """`name`, or `name` + the key's start when another sweep's parent run has that name."""
        try:
            same = self.client.search_runs([self.experiment_id], f"attributes.run_name = '{name}'", max_results=20)
        except Exception:  # a name the search syntax cannot quote  # noqa: BLE001
            return f"{name} {sweep_key[:8]}"
        others = [r for r in same if r.data.tags.get("opal.sweep_key", sweep_key) != sweep_key]
        return f"{name} {sweep_key[:8]}" if others else name

    def _provenance(self, tags: dict[str, str]) -> dict[str, str]:
        commit, dirty = git_commit()
        found = {"mlflow.user": user(), "opal.version": package_version(), "mlflow.source.type": "LOCAL"}
        if "opal.workflow" in tags:
            found["mlflow.source.name"] = tags["opal.workflow"]
        if commit:
            found.update({"mlflow.source.git.commit": commit, "opal.git_dirty": str(dirty).lower()})
        return found

    def start_sweep(self, sweep_key: str, name: str, params: dict[str, Any], tags: dict[str, str]) -> None:
        """`tags` may hold `opal.description` (shown as the run's and the experiment's note)."""
        self.parent_id = self._open("opal.sweep_key", sweep_key, self._distinct_name(name, sweep_key), params, None)
        if "protocol" in params:  # no number passes as "paper protocol" when a setting says otherwise
            tags = {**tags, "opal.protocol": str(params["protocol"]),
                    "opal.protocol.overrides": ",".join(params.get("protocol_overrides") or []) or "none"}
        self.provenance = self._provenance(tags)
        experiment = self.client.get_experiment(self.experiment_id)
        if KIND not in experiment.tags:  # MLflow 3's UI opens runs, not its GenAI trace pages
            self.client.set_experiment_tag(self.experiment_id, KIND, "custom_model_development")
        extra = dict(self.provenance)
        if tags.get("opal.description"):
            extra[NOTE] = tags["opal.description"]
            self.client.set_experiment_tag(self.experiment_id, NOTE, tags["opal.description"])
        self._set_tags(self.parent_id, {**tags, **extra})
        stale = self.client.search_runs(
            [self.experiment_id],
            f"tags.`mlflow.parentRunId` = '{self.parent_id}' and attributes.status = 'RUNNING'")
        for run in stale:  # cells left RUNNING by a killed driver: closed, then reopened below
            self._mark_killed(run)

    def _mark_killed(self, run) -> None:
        self.client.set_terminated(run.info.run_id, "KILLED")
        killed = int(run.data.tags.get("opal.killed_attempts", "0")) + 1
        self.client.set_tag(run.info.run_id, "opal.killed_attempts", str(killed))

    def start_cell(self, cell_key: str, name: str, params: dict[str, Any]) -> None:
        self.cell_runs[cell_key] = self._open("opal.cell_key", cell_key, name, params, self.parent_id)
        self._set_tags(self.cell_runs[cell_key], self.provenance)

    # -- logging ----------------------------------------------------------------------
    def _set_tags(self, run_id: str, tags: dict[str, str]) -> None:
        known = self._state(run_id)[0]
        fresh = [self._RunTag(k, v) for k, v in tags.items() if known.get(k) != v]
        if fresh:
            self.client.log_batch(run_id, tags=fresh)
            known.update({t.key: t.value for t in fresh})

    def _log_metrics(self, run_id: str, points: list[tuple[str, float, int]], tags: dict[str, str] | None = None) -> None:
        """`tags` go in the same request as the last metrics, so a crash cannot separate them."""
        now = self.now_ms()
        metrics = [self._Metric(k, v if math.isfinite(v) else float("nan"), now, s) for k, v, s in points]
        starts = range(0, len(metrics), BATCH) or [0]
        for i in starts:
            last = [self._RunTag(k, v) for k, v in (tags or {}).items()] if i == starts[-1] else []
            self.client.log_batch(run_id, metrics=metrics[i:i + BATCH], tags=last)
        known, present = self._state(run_id)
        known.update(tags or {})
        present.update({k: v for k, v, _ in points})  # what `log_cell_metrics` compares against
        seen = self.points_seen.setdefault(run_id, {})
        for name, value, step in points:  # marked only once sent: a batch that failed is sent again
            seen.setdefault(name, set()).add((step, _value_id(value)))

    def _unseen(self, run_id: str, points: list[tuple[str, float, int]]) -> list[tuple[str, float, int]]:
        """The points not logged to `run_id` yet (this session, or before it for a reopened run);
        `_log_metrics` marks them as logged once the server took them."""
        seen = self.points_seen.setdefault(run_id, {})
        fresh, taken = [], set()
        for name, value, step in points:
            if name not in seen:
                seen[name] = set()
                if run_id in self.reopened and name in self.metrics_present.get(run_id, {}):
                    seen[name] = {(m.step, _value_id(m.value)) for m in self.client.get_metric_history(run_id, name)}
            ident = (step, _value_id(value))
            if ident not in seen[name] and (name, ident) not in taken:
                taken.add((name, ident))
                fresh.append((name, value, step))
        return fresh

    def log_live(self, cell_key: str, points: Points) -> None:
        run_id = self.cell_runs[cell_key]
        self._log_metrics(run_id, self._unseen(run_id, [(k, v, step) for step, values in points
                                                        for k, v in values.items()]))

    def log_stage(self, cell_key: str, stage: str, node_key: str, status: str, metrics: dict[str, float],
                  series: Series, artifact: str) -> None:
        run_id = self.cell_runs[cell_key]
        known = self._state(run_id)[0]
        if known.get(f"opal.stage.{stage}.key") != node_key:
            points = [(k, v, 0) for k, v in metrics.items()]
            points += [(k, v, step) for k, pts in series.items() for step, v in pts]
            self._log_metrics(run_id, self._unseen(run_id, points), {f"opal.stage.{stage}.key": node_key})
        self._set_tags(run_id, {f"opal.stage.{stage}.key": node_key, f"opal.stage.{stage}.status": status,
                                f"opal.artifact.{stage}": artifact})

    def log_cell_metrics(self, cell_key: str, metrics: dict[str, float]) -> None:
        run_id = self.cell_runs[cell_key]
        present = self._state(run_id)[1]
        fresh = [(k, v, 0) for k, v in metrics.items() if present.get(k) != v and not (math.isnan(v) and k in present)]
        if fresh:
            self._log_metrics(run_id, fresh)
            present.update({k: v for k, v, _ in fresh})

    def log_sweep_summary(self, metrics: dict[str, float], files: dict[str, str]) -> None:
        present = self._state(self.parent_id)[1]
        fresh = [(k, v, 0) for k, v in metrics.items() if present.get(k) != v]
        if fresh:
            self._log_metrics(self.parent_id, fresh)
            present.update({k: v for k, v, _ in fresh})
        for name, text in files.items():
            self.client.log_text(self.parent_id, text, name)

    def log_failure(self, cell_key: str, stage: str, node_key: str, headline: str, traceback_file: Path) -> None:
        run_id = self.cell_runs[cell_key]
        self._set_tags(run_id, {"opal.error": f"{stage}: {headline}"[:5000], f"opal.stage.{stage}.status": "failed"})
        self.client.log_artifact(run_id, str(traceback_file), "failures")

    def log_dataset(self, cell_key: str, name: str, node_key: str, source: str, columns: dict[str, str]) -> None:
        from mlflow.data.dataset_source_registry import resolve_dataset_source
        from mlflow.data.meta_dataset import MetaDataset
        from mlflow.entities import DatasetInput, InputTag

        run_id = self.cell_runs[cell_key]
        if self.logged.get(run_id, {}).get("opal.dataset.key") == node_key:
            return
        with warnings.catch_warnings():  # a local path resolves to two equal source kinds; MLflow warns
            warnings.simplefilter("ignore", UserWarning)
            resolved = resolve_dataset_source(source)
        dataset = MetaDataset(resolved, name=name, digest=node_key[:DIGEST_CHARS], schema=_schema(columns))
        tags = [InputTag("mlflow.data.context", "training"), InputTag("opal.stage_key", node_key)]
        self.client.log_inputs(run_id, datasets=[DatasetInput(dataset._to_mlflow_entity(), tags)])
        self._set_tags(run_id, {"opal.dataset.key": node_key})

    def log_files(self, cell_key: str, stage: str, node_key: str, files: dict[str, Path]) -> None:
        run_id = self.cell_runs[cell_key]
        if not files or self.logged.get(run_id, {}).get(f"opal.files.{stage}") == node_key:
            return
        for path in files.values():
            self.client.log_artifact(run_id, str(path), stage)
        self._set_tags(run_id, {f"opal.files.{stage}": node_key})

    def finish_cell(self, cell_key: str, status: str) -> None:
        run_id = self.cell_runs[cell_key]
        if status == "FINISHED" and "opal.error" in self.logged.get(run_id, {}):  # an earlier failure, now fixed
            self.client.delete_tag(run_id, "opal.error")
            self.logged[run_id].pop("opal.error")
        self.client.set_terminated(run_id, status)

    def finish_sweep(self, status: str) -> None:
        if self.parent_id:
            self.client.set_terminated(self.parent_id, status)


def _schema(columns: dict[str, str]):
    """An MLflow schema from Arrow type names ('float', 'int64', 'bool', 'fixed_size_list<...>')."""
    from mlflow.types import ColSpec, DataType, Schema
    from mlflow.types.schema import Array

    kinds = {"float": DataType.float, "double": DataType.double, "int64": DataType.long, "int32": DataType.integer,
             "bool": DataType.boolean, "string": DataType.string}
    specs = []
    for name, arrow in columns.items():
        if "list" in arrow:
            inner = "double" if "double" in arrow else "float"
            specs.append(ColSpec(Array(kinds[inner]), name))
        elif arrow in kinds:
            specs.append(ColSpec(kinds[arrow], name))
    return Schema(specs) if specs else None


def log_report(tracking_uri: str, experiment: str, sweep_key: str, folder: Path,
               artifact_path: str = "report") -> str | None:
    """Copy the files under `folder` into the artifacts of the sweep's parent run (found by
    its `opal.sweep_key` tag) under `artifact_path`; the run's status is left as it is.
    Returns the run id, or None when the tracking store has no run of that sweep."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    found = client.get_experiment_by_name(experiment)
    if found is None:
        return None
    runs = client.search_runs([found.experiment_id], f"tags.`opal.sweep_key` = '{sweep_key}'", max_results=1)
    if not runs:
        return None
    run_id = runs[0].info.run_id
    client.log_artifacts(run_id, str(folder), artifact_path)
    return run_id


def latest_sweep_config(tracking_uri: str, experiment: str) -> dict[str, Any] | None:
    """The resolved config (`resolved_config.json`) of the latest parent run of the sweep
    named `experiment`, or None when there is none."""
    import json
    import tempfile

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri)
    found = client.get_experiment_by_name(experiment)
    if found is None:
        return None
    runs = client.search_runs([found.experiment_id], "tags.`opal.sweep_key` != ''",
                              order_by=["attributes.start_time DESC"], max_results=1)
    if not runs:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = client.download_artifacts(runs[0].info.run_id, "resolved_config.json", tmp)
        except Exception:  # the run never reached its summary
            return None
        return json.loads(Path(path).read_text())
