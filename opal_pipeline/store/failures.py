"""Why stages failed: one traceback file per failed node, under the store root.

Layout::

    failures/<stage>/<key>.txt    the latest failure of that node: a header (stage, label,
                                  key, time) and the full error text with its traceback

A rerun that fails again replaces the file; a node that later succeeds keeps it until it is
pruned: each stage folder holds the `keep` most recent files. Files are written through a
temp file and `os.replace`, so a reader never sees half of one. On a remote store these live
in the driver's local cache folder (the driver writes them; workers never do).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from opal_pipeline.store.atomic import write_text_atomic

FAILURES = "failures"
KEEP = 5


@dataclass(frozen=True)
class Failure:
    stage: str
    key: str
    path: Path
    headline: str  # the error's first line
    mtime: float


class FailureLog:
    def __init__(self, root: Path | str, keep: int = KEEP):
        self.folder = Path(root) / FAILURES
        self.keep = keep

    def path_of(self, stage: str, key: str) -> Path:
        return self.folder / stage / f"{key}.txt"

    def record(self, stage: str, key: str, label: str, error: str) -> Path:
        """Write the failure of node `key` and prune the stage's older files; returns its path."""
        target = self.path_of(stage, key)
        target.parent.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        text = f"stage: {stage}\nlabel: {label}\nkey: {key}\nat: {stamp}\n\n{error.rstrip()}\n"
        write_text_atomic(target, text)
        self._prune(target.parent)
        return target

    def _prune(self, folder: Path) -> None:
        files = sorted(folder.glob("*.txt"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in files[self.keep:]:
            old.unlink(missing_ok=True)

    def list(self) -> list[Failure]:
        """Every kept failure, newest first."""
        found = []
        for path in self.folder.glob("*/*.txt") if self.folder.is_dir() else []:
            body = path.read_text().split("\n\n", 1)
            headline = body[1].strip().splitlines()[0] if len(body) > 1 and body[1].strip() else ""
            found.append(Failure(path.parent.name, path.stem, path, headline, path.stat().st_mtime))
        return sorted(found, key=lambda f: f.mtime, reverse=True)
