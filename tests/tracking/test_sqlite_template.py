"""New SQLite tracking databases are copies of a migrated template (tracking/sqlite_template.py)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from opal_pipeline.tracking.mlflow_tracker import MlflowTracker, seed_sqlite_database
from opal_pipeline.store.filesystems import cache_root
from opal_pipeline.tracking.sqlite_template import seed_from_template, sqlite_file


def fake_build(uri: str) -> None:
    """What MLflow leaves in a new file, in miniature: a schema and its Default experiment."""
    with sqlite3.connect(sqlite_file(uri)) as connection:
        connection.execute("CREATE TABLE experiments (experiment_id INTEGER, name TEXT)")
        connection.execute("INSERT INTO experiments VALUES (0, 'Default')")
    connection.close()


def rows(path: Path) -> list[tuple]:
    with sqlite3.connect(path) as connection:
        found = connection.execute("SELECT * FROM experiments").fetchall()
    connection.close()
    return found


def test_sqlite_file_reads_absolute_and_relative_uris_and_nothing_else():
    assert sqlite_file("sqlite:////tmp/store/mlflow.db") == Path("/tmp/store/mlflow.db")
    assert sqlite_file("sqlite:///mlflow.db") == Path("mlflow.db")
    assert sqlite_file("sqlite:///:memory:") is None
    assert sqlite_file("http://127.0.0.1:5000") is None
    assert sqlite_file("file:///tmp/mlruns") is None


def test_a_new_file_is_a_copy_of_the_template_without_the_default_experiment(tmp_path, monkeypatch):
    monkeypatch.setenv("OPAL_CACHE_DIR", str(tmp_path / "cache"))
    builds = []
    target = tmp_path / "store" / "mlflow.db"
    placed = seed_from_template(f"sqlite:///{target}", "9.9", lambda uri: (builds.append(uri), fake_build(uri)))
    assert placed and rows(target) == []
    assert (tmp_path / "cache" / "mlflow-9.9-empty.db").exists()
    second = tmp_path / "other" / "mlflow.db"
    assert seed_from_template(f"sqlite:///{second}", "9.9", lambda uri: builds.append(uri))
    assert len(builds) == 1, "the template is built once per MLflow version"
    assert sorted(p.name for p in second.parent.iterdir()) == ["mlflow.db"], "no temporary file is left"


def test_an_existing_file_is_left_alone(tmp_path, monkeypatch):
    monkeypatch.setenv("OPAL_CACHE_DIR", str(tmp_path / "cache"))
    target = tmp_path / "mlflow.db"
    fake_build(f"sqlite:///{target}")
    before = target.read_bytes()
    assert not seed_from_template(f"sqlite:///{target}", "9.9", fake_build)
    assert target.read_bytes() == before
    assert not (tmp_path / "cache").exists(), "nothing is built for a file that is already there"


def test_an_unusable_cache_leaves_the_file_to_mlflow(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("OPAL_CACHE_DIR", str(blocker / "cache"))
    target = tmp_path / "mlflow.db"
    assert not seed_from_template(f"sqlite:///{target}", "9.9", fake_build)
    assert not target.exists()


def test_mlflow_opens_the_copy_with_its_own_default_experiment_and_logs(tmp_path, monkeypatch):
    """The real template (built once in this test session's cache): MLflow gives the copy a
    Default experiment under the opening process's folder, as on a file it built itself."""
    import mlflow

    from mlflow.tracking import MlflowClient

    assert seed_sqlite_database(f"sqlite:///{tmp_path / 'first.db'}")
    assert (cache_root() / f"mlflow-{mlflow.__version__}-empty.db").exists()
    assert not seed_sqlite_database(f"sqlite:///{tmp_path / 'first.db'}"), "the file is there now"
    assert not seed_sqlite_database("http://127.0.0.1:5000")
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    uri = f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}"
    tracker = MlflowTracker(uri, "copied", artifact_root=tmp_path / "artifacts")
    client = MlflowClient(tracking_uri=uri)
    default = client.get_experiment("0")
    assert default.name == "Default" and Path(default.artifact_location.removeprefix("file://")).parent == here / "mlruns"
    run = client.create_run(tracker.experiment_id)
    client.log_metric(run.info.run_id, "loss", 0.5, step=1)
    assert [m.value for m in client.get_metric_history(run.info.run_id, "loss")] == [0.5]
