"""Write a file or a folder so that readers see all of it or nothing: the one helper for it.

A temporary sibling is written, fsynced and renamed over the target (os.replace); on any
error it is removed and the target is left as it was. (Artifacts have their own, bigger
version of this: ArtifactStore.publishing, which also hashes and writes a manifest.)"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_output(out: Path | str, folder: bool = False, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path next to `out` (a file, or an empty folder if `folder`); on success
    it is fsynced and renamed to `out` (os.replace); on any error it is removed, and `out` is
    left as it was.  A folder `out` that already exists is refused (FileExistsError). `mode`:
    the file's permissions, set before anything is written (0o600 for a file holding a token)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if folder and out.exists():
        raise FileExistsError(f"{out}: already exists; remove it or choose another --out")
    if folder:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    else:
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.fchmod(fd, 0o644 if mode is None else mode)  # mkstemp's 0o600 would otherwise stick
        os.close(fd)
        tmp = Path(name)
    try:
        yield tmp
        for path in (tmp.rglob("*") if folder else [tmp]):
            if path.is_file():
                with open(path, "rb") as handle:
                    os.fsync(handle.fileno())
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True) if folder else tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(out: Path | str, text: str, mode: int | None = None) -> Path:
    """`out` replaced whole by `text` (see atomic_output); returns `out`."""
    with atomic_output(out, mode=mode) as tmp:
        tmp.write_text(text)
    return Path(out)
