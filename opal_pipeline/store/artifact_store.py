"""A content-addressed artifact store on a local (or shared, POSIX) filesystem.

Layout under the root::

    artifacts/<stage>/<key>/<files...>      one finished stage output
    artifacts/<stage>/<key>/manifest.json   written last: its presence means "done"
    tmp/<key>.<random>/                     work in progress, never read as done
    quarantine/<key>.<time>/                artifacts whose files no longer match the manifest

Publishing is atomic: files are written and fsynced in a temp folder on the same
filesystem, the manifest is written last, and one `os.rename` of the folder publishes it.
A crash at any point leaves either nothing or a complete artifact.

The root may also be a URI (``s3://``, ``gs://``, ``hdfs://``, ``file://``): the files then live
on that filesystem (see `filesystems` for its layout and what is atomic there), and `root` is
a local cache folder where a node materializes the inputs it reads (verified against the
manifest's sha256) and writes the outputs it publishes. A local path is used in place.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from opal_pipeline.store.filesystems import RemoteFiles, default_cache_dir, fetch_verified, is_uri
from opal_pipeline.store.keys import file_sha256
from opal_pipeline.store.provenance import made_by

MANIFEST = "manifest.json"


class CorruptArtifactError(RuntimeError):
    """An artifact's files do not match the hashes its manifest recorded."""


@dataclass(frozen=True)
class Artifact:
    """A finished, verified stage output: its (local) folder and its manifest; `uri` is the
    manifest's URI when the store is remote."""

    key: str
    path: Path
    manifest: dict[str, Any]
    uri: str = ""

    @property
    def location(self) -> str:
        """Where the artifact is published: its manifest URI, or its local folder."""
        return self.uri or str(self.path)

    def file(self, name: str) -> Path:
        return self.path / name


def _fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ArtifactStore:
    """Stage outputs keyed by stage key; see the module docstring for the layout."""

    def __init__(self, root: Path | str, cache_dir: Path | str | None = None, filesystem: Any = None):
        """`root`: a folder or a URI; `cache_dir`: a remote store's local cache (default
        $OPAL_CACHE_DIR or ~/.cache/opal-pipe); `filesystem`: see `RemoteFiles`."""
        self.uri = str(root).rstrip("/") if is_uri(str(root)) else ""
        self.remote = RemoteFiles(self.uri, filesystem) if self.uri else None
        if self.remote is not None:  # root: this node's cache of the remote store
            self.root = Path(cache_dir or default_cache_dir(self.uri)).resolve()
        else:
            self.root = Path(root).resolve()
        (self.root / "artifacts").mkdir(parents=True, exist_ok=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)

    @property
    def location(self) -> str:
        """What every node opens this store by: the URI, or the local folder."""
        return self.uri or str(self.root)

    def location_of(self, stage: str, key: str) -> str:
        if self.remote is not None:
            return self.remote.manifest_uri(stage, key)
        return str(self.artifact_dir(stage, key))

    def artifact_dir(self, stage: str, key: str) -> Path:
        return self.root / "artifacts" / stage / key

    def exists(self, stage: str, key: str) -> bool:
        """True if a published artifact (manifest present) exists; does not verify hashes."""
        if self.remote is not None:
            return self.remote.exists(stage, key)
        return (self.artifact_dir(stage, key) / MANIFEST).is_file()

    def open(self, stage: str, key: str, verify: bool = True, files: list[str] | None = None) -> Artifact | None:
        """The artifact if it is published and (when `verify`) intact, else None.

        An artifact whose files no longer match their recorded hashes is moved to
        quarantine/ (so it is recomputed, never silently used) and None is returned.
        On a remote store the files are materialized into the local cache and always
        verified; `files` limits that to the named ones (e.g. the driver's metrics.json).
        """
        if self.remote is not None:
            return self._open_remote(stage, key, files)
        folder = self.artifact_dir(stage, key)
        manifest_path = folder / MANIFEST
        if not manifest_path.is_file():
            return None
        try:
            manifest = json.loads(manifest_path.read_text())
            if verify:
                self._verify(folder, manifest)
        except (CorruptArtifactError, json.JSONDecodeError, OSError) as err:
            self._quarantine(folder, key, reason=str(err))
            return None
        return Artifact(key=key, path=folder, manifest=manifest)

    def _open_remote(self, stage: str, key: str, names: list[str] | None) -> Artifact | None:
        assert self.remote is not None
        manifest = self.remote.read_manifest(stage, key)
        if manifest is None:
            return None
        folder = self.artifact_dir(stage, key)
        recorded = manifest.get("files", {})
        wanted = sorted(recorded) if names is None else [n for n in names if n in recorded]
        try:
            if "blobs" not in manifest:
                raise ValueError("manifest names no blob prefix")
            fetch_verified(self.remote, manifest["blobs"], recorded, wanted, folder)
        except (ValueError, FileNotFoundError) as err:  # tampered or lost: recompute, never use
            self.remote.quarantine(stage, key, str(err))
            return None
        folder.mkdir(parents=True, exist_ok=True)
        if not (folder / MANIFEST).is_file():
            part = folder / f".{MANIFEST}.{uuid.uuid4().hex[:8]}.part"
            part.write_text(json.dumps(manifest, indent=1, sort_keys=True))
            os.replace(part, folder / MANIFEST)
        return Artifact(key=key, path=folder, manifest=manifest, uri=self.remote.manifest_uri(stage, key))

    def localize(self, path: Path | str) -> Path | None:
        """A local, verified copy of an artifact file named by its path in any node's cache
        (``.../artifacts/<stage>/<key>/<name>``), or None if that is not such a path."""
        parts = Path(path).parts
        if "artifacts" not in parts:
            return None
        i = len(parts) - 1 - parts[::-1].index("artifacts")
        if len(parts) < i + 4:
            return None
        stage, key, name = parts[i + 1], parts[i + 2], "/".join(parts[i + 3:])
        found = self.open(stage, key, files=[name])
        return found.file(name) if found is not None else None

    def _verify(self, folder: Path, manifest: dict[str, Any]) -> None:
        for name, meta in manifest["files"].items():
            path = folder / name
            if not path.is_file():
                raise CorruptArtifactError(f"{path}: missing (recorded in the manifest)")
            if path.stat().st_size != meta["bytes"] or file_sha256(path) != meta["sha256"]:
                raise CorruptArtifactError(f"{path}: content does not match its recorded sha256")

    def _quarantine(self, folder: Path, key: str, reason: str) -> None:
        target = self.root / "quarantine" / f"{key}.{time.time_ns()}"
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(folder, target)
            (target / "QUARANTINED.txt").write_text(reason + "\n")
        except OSError:
            shutil.rmtree(folder, ignore_errors=True)

    @contextmanager
    def publishing(self, stage: str, key: str, manifest: dict[str, Any]) -> Iterator[Path]:
        """Yield an empty temp folder; on clean exit, publish its files under `key`.

        `manifest` (JSON-able: params, inputs, timings...) is extended with the files'
        hashes and written last. If the body raises, the temp folder is removed and
        nothing is published. If another worker published the same key first, its
        (identical by construction) artifact is kept and this one discarded.
        """
        tmp = self.root / "tmp" / f"{key}.{uuid.uuid4().hex[:12]}"
        tmp.mkdir(parents=True)
        if self.remote is not None:
            with self._publishing_remote(stage, key, manifest, tmp) as out:
                yield out
            return
        try:
            yield tmp
            files = {}
            for path in sorted(p for p in tmp.rglob("*") if p.is_file()):
                _fsync_path(path)
                name = path.relative_to(tmp).as_posix()
                files[name] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
            full = {"made_by": made_by(), **manifest, "key": key, "stage": stage, "files": files}
            manifest_tmp = tmp / (MANIFEST + ".part")
            manifest_tmp.write_text(json.dumps(full, indent=1, sort_keys=True))
            _fsync_path(manifest_tmp)
            os.rename(manifest_tmp, tmp / MANIFEST)
            _fsync_path(tmp)
            final = self.artifact_dir(stage, key)
            final.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.rename(tmp, final)
            except OSError:
                if not self.exists(stage, key):
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
            _fsync_path(final.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    @contextmanager
    def _publishing_remote(self, stage: str, key: str, manifest: dict[str, Any], tmp: Path) -> Iterator[Path]:
        """Files written locally into `tmp`, uploaded under a fresh blob prefix, then the
        manifest written last (see `filesystems`); `tmp` then becomes the cached copy."""
        assert self.remote is not None
        prefix = ""
        try:
            yield tmp
            files = {}
            for path in sorted(p for p in tmp.rglob("*") if p.is_file()):
                name = path.relative_to(tmp).as_posix()
                files[name] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
            prefix = self.remote.new_blob_prefix(stage, key)
            for name in files:
                self.remote.upload(tmp / name, prefix, name)
            full = {"made_by": made_by(), **manifest, "key": key, "stage": stage, "files": files, "blobs": prefix}
            text = json.dumps(full, indent=1, sort_keys=True)
            if not self.remote.publish_manifest(stage, key, text):
                self.remote.delete_prefix(prefix)  # another worker published this key first
            (tmp / MANIFEST).write_text(text)
            final = self.artifact_dir(stage, key)
            final.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.rename(tmp, final)  # keep the outputs as this node's cached copy
            except OSError:
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            if prefix and not self.remote.exists(stage, key):
                self.remote.delete_prefix(prefix)
            raise

    def clean_tmp(self, older_than_s: float = 0.0) -> int:
        """Remove abandoned temp folders (from killed workers); returns how many. On a
        remote store also the blob prefixes that no manifest names."""
        removed = self.remote.gc_blobs(older_than_s) if self.remote is not None else 0
        now = time.time()
        for entry in (self.root / "tmp").iterdir():
            if now - entry.stat().st_mtime >= older_than_s:
                shutil.rmtree(entry, ignore_errors=True)
                removed += 1
        return removed
