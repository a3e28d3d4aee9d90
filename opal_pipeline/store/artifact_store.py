"""A content-addressed artifact store on a local (or shared, POSIX) filesystem.

Layout under the root::

    artifacts/<stage>/<key>/<files...>      one finished stage output
    artifacts/<stage>/<key>/manifest.json   written last: its presence means "done"
    tmp/<key>.<random>/                     work in progress, never read as done
    quarantine/<key>.<time>/                artifacts whose files no longer match the manifest

Publishing is atomic: files are written and fsynced in a temp folder on the same
filesystem, the manifest is written last, and one `os.rename` of the folder publishes it.
A crash at any point leaves either nothing or a complete artifact.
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

from opal_pipeline.store.keys import file_sha256

MANIFEST = "manifest.json"


class CorruptArtifactError(RuntimeError):
    """An artifact's files do not match the hashes its manifest recorded."""


@dataclass(frozen=True)
class Artifact:
    """A finished, verified stage output: its folder and its manifest."""

    key: str
    path: Path
    manifest: dict[str, Any]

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

    def __init__(self, root: Path | str):
        self.root = Path(root).resolve()
        (self.root / "artifacts").mkdir(parents=True, exist_ok=True)
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)

    def artifact_dir(self, stage: str, key: str) -> Path:
        return self.root / "artifacts" / stage / key

    def exists(self, stage: str, key: str) -> bool:
        """True if a published artifact (manifest present) exists; does not verify hashes."""
        return (self.artifact_dir(stage, key) / MANIFEST).is_file()

    def open(self, stage: str, key: str, verify: bool = True) -> Artifact | None:
        """The artifact if it is published and (when `verify`) intact, else None.

        An artifact whose files no longer match their recorded hashes is moved to
        quarantine/ (so it is recomputed, never silently used) and None is returned.
        """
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
        try:
            yield tmp
            files = {}
            for path in sorted(p for p in tmp.rglob("*") if p.is_file()):
                _fsync_path(path)
                name = path.relative_to(tmp).as_posix()
                files[name] = {"sha256": file_sha256(path), "bytes": path.stat().st_size}
            full = {**manifest, "key": key, "stage": stage, "files": files}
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

    def clean_tmp(self, older_than_s: float = 0.0) -> int:
        """Remove abandoned temp folders (from killed workers); returns how many."""
        removed = 0
        now = time.time()
        for entry in (self.root / "tmp").iterdir():
            if now - entry.stat().st_mtime >= older_than_s:
                shutil.rmtree(entry, ignore_errors=True)
                removed += 1
        return removed
