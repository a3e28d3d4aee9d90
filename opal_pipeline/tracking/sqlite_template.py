"""A new SQLite tracking database copied from a migrated template instead of built by MLflow.

MLflow builds an empty SQLite file by running every one of its schema migrations (alembic), each
committed on its own; every new store paid that on its first sweep, and the test suite on each
of its stores. On an idle AMD EPYC model 49 it is about 1 s: the tiny sweep on a new store took
13.3 s without the template and 12.4 s with it (median of 4 paired runs, farm-bench); with the
disk and cores busy it took 9 s of wall time against 0.13 s for the copy. The template is made
once per MLflow version, by MLflow itself, in opal-pipe's cache folder
(store/filesystems.cache_root: `$OPAL_CACHE_DIR`, else `~/.cache/opal-pipe`). It holds no
Default experiment: MLflow creates that when it first opens the copy, with this process's
artifact root and clock, exactly as on a file it had built itself.

An unusable cache folder or disk (an OSError or a SQLite error here) leaves the file absent,
and MLflow builds it the slow way; nothing is half-written: copies land under a temporary name and are
linked into place only if no file is there yet (two drivers on one new store both stay correct).
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import tempfile
from pathlib import Path
from typing import Callable

from opal_pipeline.store.filesystems import cache_root

DEFAULT_EXPERIMENT_ID = 0


def sqlite_file(tracking_uri: str) -> Path | None:
    """The database file of a `sqlite:///...` tracking URI (None for any other kind of URI, or an
    in-memory database)."""
    prefix = "sqlite:///"
    if not tracking_uri.startswith(prefix):
        return None
    path = tracking_uri[len(prefix):].split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


def seed_from_template(tracking_uri: str, mlflow_version: str, build: Callable[[str], None]) -> bool:
    """Put a copy of the migrated empty database at the URI's file when there is no file there yet.

    `build(uri)` makes MLflow initialise a database at `uri` (called once per MLflow version, when
    the template is missing). Returns whether this call placed the file.
    """
    target = sqlite_file(tracking_uri)
    if target is None or target.exists():
        return False
    try:
        template = _template(mlflow_version, build)
        target.parent.mkdir(parents=True, exist_ok=True)
        return _place(template, target)
    except (OSError, sqlite3.Error):
        return False


def _template(mlflow_version: str, build: Callable[[str], None]) -> Path:
    """The cached empty database of this MLflow version, made with `build` if it is not there."""
    folder = cache_root()
    template = folder / f"mlflow-{mlflow_version}-empty.db"
    if template.exists():
        return template
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as scratch:
        built = Path(scratch) / "empty.db"
        build(f"sqlite:///{built}")
        with sqlite3.connect(built) as connection:
            connection.execute("DELETE FROM experiments WHERE experiment_id = ?", (DEFAULT_EXPERIMENT_ID,))
        connection.close()
        os.replace(built, template)  # atomic: a racing builder's identical file is simply replaced
    return template


def _place(template: Path, target: Path) -> bool:
    """Copy `template` to `target` unless a file appears there first (then leave that one)."""
    handle, scratch = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(handle)
    try:
        shutil.copyfile(template, scratch)
        try:
            os.link(scratch, target)
        except FileExistsError:
            return False
        return True
    finally:
        os.unlink(scratch)
