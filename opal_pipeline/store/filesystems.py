"""Where a store's bytes live: a local (or shared POSIX) folder, or any pyarrow filesystem URI.

`ArtifactStore(root_or_uri)` picks a backend with `is_uri`:

* a path (``stores``, ``/mnt/shared/opal``): the local layout of `artifact_store`, zero-copy —
  stages read the published files in place; publishing is one ``os.rename`` of a folder.
* a URI (``s3://bucket/prefix``, ``gs://bucket/prefix``, ``hdfs://host/path``,
  ``file:///abs/path``): `RemoteFiles` below, through ``pyarrow.fs.FileSystem.from_uri``.
  Stages still get local `Path`s: a node downloads (and verifies) its inputs into a local,
  content-addressed cache, writes its outputs into a local temp folder, and the store uploads
  them when it publishes.

Remote layout under the URI::

    blobs/<stage>/<key>.<random>/<files...>   one upload attempt's files, never modified after
    artifacts/<stage>/<key>/manifest.json     the publish point: names its blob prefix and the
                                              sha256 and size of every file
    quarantine/<key>.<time>.json              manifests whose files no longer matched

What is atomic where:

* Object stores (S3 and S3-compatible, GCS): no rename exists, so nothing is renamed. The
  files go under a fresh blob prefix first; the manifest — one small object, written with a
  single PUT, which object stores make visible all at once or not at all — is written last
  and is the only thing a reader looks for. A reader that finds a manifest reads exactly the
  files it names, which were complete before it was written. pyarrow's filesystems offer no
  conditional PUT (If-None-Match / ifGenerationMatch=0), so "publish if absent" is a check
  then a PUT: two workers racing on one key may both write; the last manifest wins, and both
  name complete, immutable file sets whose bytes are identical by construction (a stage key
  fixes its output), so every reader sees one complete artifact either way. The loser's blob
  prefix is left for `gc_blobs`.
* HDFS and local filesystems through ``file://``: the manifest is written to a temp name and
  moved into place (``FileSystem.move``: a rename, atomic on POSIX and on HDFS's namenode),
  so no reader sees a half-written manifest.
* Readers always verify: every file a node uses is hashed against the manifest after download;
  a mismatch quarantines the manifest (the artifact is recomputed, never used).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import uuid
from pathlib import Path
from typing import Any, Iterable

from opal_pipeline.store.keys import file_sha256

MANIFEST = "manifest.json"
_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://")
_CHUNK = 1 << 22


def is_uri(root: str | os.PathLike) -> bool:
    """True for ``scheme://...`` (s3, gs, hdfs, file, ...); False for plain paths."""
    return isinstance(root, str) and bool(_URI.match(root))


def cache_root() -> Path:
    """opal-pipe's cache folder on this machine: $OPAL_CACHE_DIR, else ~/.cache/opal-pipe."""
    return Path(os.environ.get("OPAL_CACHE_DIR") or Path.home() / ".cache" / "opal-pipe")


def default_cache_dir(uri: str) -> Path:
    """cache_root(), one folder per store URI."""
    return cache_root() / hashlib.sha256(uri.encode()).hexdigest()[:16]


class RemoteFiles:
    """The remote side of a store: manifests and blobs on a pyarrow filesystem."""

    def __init__(self, uri: str, filesystem: Any = None):
        """`filesystem`: a pyarrow FileSystem to use instead of the URI's own (tests pass an
        in-memory one); the URI's path part is still the base."""
        import pyarrow.fs as pafs

        self.uri = uri.rstrip("/")
        self.fs, path = pafs.FileSystem.from_uri(self.uri)
        if filesystem is not None:
            self.fs = filesystem
        self.base = path.rstrip("/")
        self.name = self.uri.split("?", 1)[0]  # without query options (endpoint_override=...)
        # pyarrow's in-memory "mock" filesystem stands in for an object store in tests
        self.object_store = self.fs.type_name in ("s3", "gcs", "abfs", "mock")
        self.fs.create_dir(self.base, recursive=True)

    # -- paths ------------------------------------------------------------------------
    def _p(self, *parts: str) -> str:
        return "/".join([self.base, *parts])

    def manifest_path(self, stage: str, key: str) -> str:
        return self._p("artifacts", stage, key, MANIFEST)

    def manifest_uri(self, stage: str, key: str) -> str:
        return f"{self.name}/artifacts/{stage}/{key}/{MANIFEST}"

    def new_blob_prefix(self, stage: str, key: str) -> str:
        """Relative to the store root: blobs/<stage>/<key>.<random>."""
        return f"blobs/{stage}/{key}.{uuid.uuid4().hex[:12]}"

    # -- reads ------------------------------------------------------------------------
    def _exists(self, path: str) -> bool:
        import pyarrow.fs as pafs

        return self.fs.get_file_info(path).type == pafs.FileType.File

    def exists(self, stage: str, key: str) -> bool:
        return self._exists(self.manifest_path(stage, key))

    def read_manifest(self, stage: str, key: str) -> dict[str, Any] | None:
        path = self.manifest_path(stage, key)
        try:
            with self.fs.open_input_stream(path) as handle:
                return json.loads(handle.read().decode())
        except FileNotFoundError:
            return None
        except OSError:
            if not self._exists(path):
                return None
            raise

    def download(self, prefix: str, name: str, target: Path) -> None:
        """Copy blob `prefix/name` to local `target` (written in place; the caller renames)."""
        with self.fs.open_input_stream(self._p(prefix, name)) as src, open(target, "wb") as dst:
            while chunk := src.read(_CHUNK):
                dst.write(chunk)

    # -- writes -----------------------------------------------------------------------
    def upload(self, local: Path, prefix: str, name: str) -> None:
        dest = self._p(prefix, name)
        self.fs.create_dir(dest.rsplit("/", 1)[0], recursive=True)
        with open(local, "rb") as src, self.fs.open_output_stream(dest) as dst:
            while chunk := src.read(_CHUNK):
                dst.write(chunk)

    def publish_manifest(self, stage: str, key: str, text: str) -> bool:
        """Write the manifest unless one exists; True if this call published (see the
        module docstring for what is atomic where)."""
        path = self.manifest_path(stage, key)
        if self._exists(path):
            return False
        self.fs.create_dir(path.rsplit("/", 1)[0], recursive=True)
        data = text.encode()
        if self.object_store:  # one PUT: the object appears whole or not at all
            with self.fs.open_output_stream(path) as handle:
                handle.write(data)
            return True
        part = f"{path}.{uuid.uuid4().hex[:12]}.part"
        with self.fs.open_output_stream(part) as handle:
            handle.write(data)
        self.fs.move(part, path)  # a rename: atomic on POSIX and HDFS
        return True

    def delete_prefix(self, prefix: str) -> None:
        try:
            self.fs.delete_dir(self._p(prefix))
        except (FileNotFoundError, OSError):
            pass

    def quarantine(self, stage: str, key: str, reason: str) -> None:
        """Unpublish: keep the manifest (and why) under quarantine/, then delete it."""
        path = self.manifest_path(stage, key)
        target = self._p("quarantine", f"{key}.{time.time_ns()}.json")
        try:
            with self.fs.open_input_stream(path) as handle:
                manifest = json.loads(handle.read().decode())
            self.fs.create_dir(self._p("quarantine"), recursive=True)
            with self.fs.open_output_stream(target) as handle:
                handle.write(json.dumps({"reason": reason, "manifest": manifest}, indent=1).encode())
        except (OSError, ValueError):
            pass
        try:
            self.fs.delete_file(path)
        except (FileNotFoundError, OSError):
            pass

    def gc_blobs(self, older_than_s: float) -> int:
        """Delete blob prefixes no manifest names (killed or losing uploads) once their newest
        file is older than `older_than_s`; returns how many."""
        import pyarrow.fs as pafs

        removed = 0
        now = time.time()
        root = self._p("blobs")
        if self.fs.get_file_info(root).type != pafs.FileType.Directory:
            return 0
        newest: dict[str, float] = {}
        for info in self.fs.get_file_info(pafs.FileSelector(root, recursive=True)):
            if info.type != pafs.FileType.File:
                continue
            rel = info.path[len(root) + 1:].split("/")
            if len(rel) < 3:
                continue
            prefix = f"blobs/{rel[0]}/{rel[1]}"
            mtime = info.mtime.timestamp() if info.mtime is not None else now
            newest[prefix] = max(newest.get(prefix, 0.0), mtime)
        for prefix, mtime in newest.items():
            if now - mtime < older_than_s:
                continue
            stage, attempt = prefix.split("/")[1:]
            manifest = self.read_manifest(stage, attempt.split(".", 1)[0])
            if manifest is None or manifest.get("blobs") != prefix:
                self.delete_prefix(prefix)
                removed += 1
        return removed


def fetch_verified(remote: RemoteFiles, prefix: str, files: dict[str, dict[str, Any]], names: Iterable[str],
                   folder: Path) -> None:
    """Make `folder/<name>` a verified local copy of each blob `prefix/<name>`.

    A file already in the cache is re-hashed and kept if it matches; otherwise it is
    downloaded to a temp name, hashed, and renamed into place (atomic, so concurrent workers
    on one node never see a partial file). ValueError if a download does not match.
    """
    for name in names:
        meta = files[name]
        target = folder / name
        if target.is_file() and target.stat().st_size == meta["bytes"] and file_sha256(target) == meta["sha256"]:
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        part = target.with_name(f".{target.name}.{uuid.uuid4().hex[:8]}.part")
        try:
            remote.download(prefix, name, part)
            if part.stat().st_size != meta["bytes"] or file_sha256(part) != meta["sha256"]:
                raise ValueError(f"{remote.name}/{prefix}/{name}: content does not match its recorded sha256")
            os.replace(part, target)
        finally:
            if part.exists():
                part.unlink()
