"""Locks shared by drivers on one store: a plain file lock, and a lease per stage key.

Both use POSIX record locks (``fcntl.lockf``), which the kernel drops when their holder
dies, on a local disk and on a shared POSIX filesystem (NFS through its lock manager,
Lustre, GPFS, CephFS). Lock files are never deleted: deleting one that a waiter has open
would let two processes "hold" two different files of one name.

`file_lock(path)`: an exclusive lock held for a block (e.g. MLflow's database created once).

`claim_stage(store_root, stage, key, published)`: one computation per stage key across
drivers. The first caller gets a `StageClaim` (it computes the stage); a heartbeat thread
renews the lease written in the lock file every `lease_s / 3` seconds. Another caller
waits until the key's manifest appears (`published()` turns true: it returns None, the
stage is cached) or takes the stage over: at once when the holder dies (the kernel drops its
lock), or when its lease expires without renewal (a hung holder, or a lock a lost NFS
client left behind); the bytes are identical by construction, so a take-over at worst
repeats work. Object stores (s3://, gs://) have no locks: see `filesystems` and
docs in README ("Two drivers on one store").
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

LEASE_S = float(os.environ.get("OPAL_STAGE_LEASE_S", "120"))
POLL_S = 0.5


@contextmanager
def file_lock(path: Path | str) -> Iterator[None]:
    """Hold an exclusive POSIX lock on `path` (created if missing) for the block; blocks."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


def lock_path(store_root: Path | str, stage: str, key: str) -> Path:
    return Path(store_root) / "locks" / stage / f"{key}.lock"


def _try_lock(fd: int) -> bool:
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError as err:
        if err.errno in (errno.EACCES, errno.EAGAIN):
            return False
        raise


def read_lease(path: Path) -> dict:
    """The lease its holder wrote ({} if none or half-written)."""
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


@dataclass
class StageClaim:
    """This process computes one stage key; `release()` (or the `with` block's end) drops it.
    `taken_over`: the claim was taken from a holder whose lease had expired."""

    path: Path
    fd: int
    lease_s: float
    taken_over: bool = False
    _stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self._write_lease()
        threading.Thread(target=self._heartbeat, daemon=True, name=f"lease {self.path.stem[:12]}").start()

    def _write_lease(self) -> None:
        lease = {"pid": os.getpid(), "host": socket.gethostname(), "expires": time.time() + self.lease_s}
        data = json.dumps(lease).encode()
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data, 0)

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.lease_s / 3):
            try:
                self._write_lease()
            except OSError:  # closed under us by release(); nothing left to renew
                return

    def release(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        try:
            os.ftruncate(self.fd, 0)
        finally:
            os.close(self.fd)

    def __enter__(self) -> "StageClaim":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


@dataclass(frozen=True)
class Busy:
    """What a non-waiting claim returns while another live driver holds the stage (its lease)."""

    lease: dict


def claim_stage(store_root: Path | str, stage: str, key: str, published: Callable[[], bool],
                lease_s: float = LEASE_S, poll_s: float = POLL_S,
                on_wait: Callable[[dict], None] | None = None, wait: bool = True) -> StageClaim | Busy | None:
    """A claim on (stage, key), or None once `published()` is true (another driver finished it).

    Waits while a live holder's lease is current; `on_wait(lease)` is called once when it
    starts waiting (to say who computes the stage). With `wait=False` it returns `Busy`
    instead of waiting.
    """
    path = lock_path(store_root, stage, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    told = False
    while True:
        if published():
            return None
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if _try_lock(fd):
            if published():  # finished between the check and the lock
                os.close(fd)
                return None
            return StageClaim(path, fd, lease_s)
        lease = read_lease(path)
        if lease and lease.get("expires", float("inf")) < time.time():
            return StageClaim(path, fd, lease_s, taken_over=True)
        os.close(fd)
        if not wait:
            return Busy(lease)
        if not told and on_wait is not None:
            on_wait(lease)
            told = True
        time.sleep(poll_s)
