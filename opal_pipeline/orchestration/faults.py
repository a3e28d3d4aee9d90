"""Fault injection for the crash-safety tests: kill the worker at a named point, once.

Set `OPAL_FAULT_INJECT="reward@write,policy@start:/some/dir"` and the first node of stage
`reward` to reach `write` (its files written, its manifest not yet) SIGKILLs its own
process; likewise `policy` at `start` (inputs loaded, nothing computed). Each fault fires
once: a marker file in the directory records it. Unset (the default), this does nothing.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

FAULT_ENV = "OPAL_FAULT_INJECT"


def maybe_crash(stage: str, point: str) -> None:
    """SIGKILL this process if `stage@point` is armed and has not fired yet."""
    spec = os.environ.get(FAULT_ENV)
    if not spec or ":" not in spec:
        return
    faults, folder = spec.split(":", 1)
    if f"{stage}@{point}" not in faults.split(","):
        return
    marker = Path(folder) / f"{stage}@{point}.fired"
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.write(fd, str(os.getpid()).encode())
    os.fsync(fd)
    os.close(fd)
    os.kill(os.getpid(), signal.SIGKILL)
