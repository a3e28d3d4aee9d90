"""A Tracker that survives tracking outages: every record queued in memory and in a journal.

`JournaledTracker` wraps the real tracker (built lazily by `connect`, so a sweep may even
start while the server is down). Each call becomes a record: appended (and fsynced) to
``<store>/tracking-journal/<destination>-<id>.jsonl``, queued in memory, then sent in order.
When sending fails because the server is unreachable (connection refused, timed out or cut off
mid-reply, SQLite locked), the driver carries on computing: one warning is printed, the records wait, and
sending is tried again on later calls with exponential backoff (2 s doubling to 60 s). When
the server answers again the queue is flushed and one line says so. `finish_sweep` waits up
to `flush_wait_s` for the server; records still unsent then stay in the journal, and the next
run on this store that logs to the same server replays them first (journals of drivers that
are gone: each live driver holds a lock on its own).

Nothing lost, nothing doubled: a record leaves the journal only after the server accepted
it (a "done" line follows it); a record is sent again only when its first reply was lost,
and then carries its original timestamp (MLflow's SQL store drops an identical metric row),
while stage metrics are skipped once their run's `opal.stage.<stage>.key` tag is set, read
fresh from the server after any failure.

With a SQLite tracking URI (the default, in the store), every record is applied under a
file lock next to the database: the first driver creates MLflow's schema while the others
wait, and two drivers of one sweep never both create a run or log a point.
"""

from __future__ import annotations

import fcntl
import hashlib
import http.client
import json
import os
import time
import uuid
from collections import deque
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Callable

from opal_pipeline.store.locks import file_lock
from opal_pipeline.tracking.sqlite_template import sqlite_file

JOURNAL_DIR = "tracking-journal"
TRANSIENT = ("connection refused", "max retries exceeded", "failed to establish", "connection aborted",
             "read timed out", "timed out", "database is locked", "temporarily unavailable",
             "remote end closed", "connection reset", "error code 502", "error code 503", "error code 504",
             "bad gateway", "service unavailable", "connection broken", "incompleteread")
Printer = Callable[[str], None]


def is_unreachable(err: BaseException) -> bool:
    """True for errors that mean "the server is away" (retry later), not "this record is wrong"."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, (ConnectionError, TimeoutError, http.client.IncompleteRead)):  # the server died mid-reply
            return True
        if any(word in str(err).lower() for word in TRANSIENT):
            return True
        err = err.__cause__ or err.__context__
    return False


def sqlite_lock_path(tracking_uri: str) -> Path | None:
    """The lock file beside a sqlite:/// database, or None for a server URI."""
    database = sqlite_file(tracking_uri)
    return None if database is None else Path(f"{database}.lock")


def quick_failing_http() -> None:
    """MLflow's HTTP client retries a refused connection for minutes by default; the journal
    retries instead, so each request gives up within seconds (unless the user set these)."""
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR", "1")
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "15")


def destination_tag(tracking_uri: str) -> str:
    """A short name of the tracking server a journal's records are for ("u" + 8 hex digits of the
    URI, a sqlite path made absolute): a run replays only the journals of its own server, so two
    sweeps of one store that log to different databases never take each other's records."""
    lock = sqlite_lock_path(tracking_uri)
    canonical = f"sqlite:///{lock.with_suffix('').resolve()}" if lock is not None else tracking_uri.rstrip("/")
    return "u" + hashlib.sha256(canonical.encode()).hexdigest()[:8]


class Journal:
    """This driver's append-only record file: {"seq", "op", "args", "ts"} lines, then {"done": seq}.
    Its name starts with the destination's tag (`destination_tag`)."""

    def __init__(self, folder: Path, tag: str):
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / f"{tag}-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}-{uuid.uuid4().hex[:6]}.jsonl"
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        fcntl.lockf(self.fd, fcntl.LOCK_EX)  # "this journal's driver is alive"

    def append(self, entry: dict) -> None:
        os.write(self.fd, (json.dumps(entry) + "\n").encode())
        os.fsync(self.fd)

    def close(self, delete: bool) -> None:
        if delete:
            self.path.unlink(missing_ok=True)
        os.close(self.fd)


def _parse(line: str) -> dict | None:
    """One journal line, or None for the half-written last line of a killed driver."""
    try:
        entry = json.loads(line)
    except ValueError:
        return None
    return entry if isinstance(entry, dict) else None


def adopt_orphans(folder: Path, own: Path, tag: str) -> list[dict]:
    """Unsent records of the journals for destination `tag` whose drivers are gone (their lock
    is free), oldest first; their files are removed. Journals named before tags existed (a
    digit first) are adopted by any destination, as they were then. Run and cell openings are
    kept even when sent: later records of those runs need them (opening is idempotent: runs
    are found by tag).

    Two drivers starting at once may both see an orphan: the one that takes its lock reads it
    and unlinks it before letting go, so the other finds the file gone (or another file under
    that name) and leaves it; no record is adopted twice."""
    records: list[dict] = []
    for path in sorted(folder.glob("*.jsonl"), key=_started):
        if path == own or not (path.name.startswith(f"{tag}-") or path.name[:1].isdigit()):
            continue
        try:
            fd = os.open(path, os.O_RDWR)
        except FileNotFoundError:
            continue  # adopted by another driver since the listing
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue  # a live driver's journal
        try:
            if not _same_file(fd, path):
                continue  # unlinked by the driver that held the lock before us
            lines = [entry for entry in map(_parse, _read_all(fd).splitlines()) if entry is not None]
            done = {line["done"] for line in lines if "done" in line}
            records += [r for r in lines
                        if "op" in r and (r["seq"] not in done or r["op"] in ("start_sweep", "start_cell"))]
            path.unlink()
        finally:
            os.close(fd)
    return records


def _read_all(fd: int) -> str:
    """The whole file open as `fd`, read through that descriptor: opening and closing another
    one (Path.read_text) would drop this process's lockf lock on the file (POSIX locks go with
    any close), letting a second driver adopt the journal before it is unlinked."""
    chunks = []
    os.lseek(fd, 0, os.SEEK_SET)
    while chunk := os.read(fd, 1 << 20):
        chunks.append(chunk)
    return b"".join(chunks).decode(errors="replace")  # a killed write may end mid-character


def _started(path: Path) -> str:
    """A journal's name without its destination tag: its start time first, so it sorts by age."""
    return path.name.split("-", 1)[1] if path.name.startswith("u") else path.name


def _same_file(fd: int, path: Path) -> bool:
    """Whether `path` still names the file open as `fd`."""
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


class JournaledTracker:
    """The Tracker protocol, journaled; see the module docstring."""

    def __init__(self, connect: Callable[[], Any], store_root: Path | str, tracking_uri: str = "",
                 printer: Printer = print, flush_wait_s: float | None = None,
                 backoff_s: tuple[float, float] = (2.0, 60.0)):
        quick_failing_http()
        self.connect = connect
        self.inner: Any = None
        self.lock_path = sqlite_lock_path(tracking_uri)
        self.printer = printer
        self.flush_wait_s = float(os.environ.get("OPAL_TRACKING_FLUSH_WAIT_S", "60")) if flush_wait_s is None \
            else flush_wait_s
        self.backoff_first, self.backoff_max = backoff_s
        folder = Path(store_root) / JOURNAL_DIR
        tag = destination_tag(tracking_uri)
        self.journal = Journal(folder, tag)
        self.pending: deque[dict] = deque()
        self.seq = 0
        self.next_try = 0.0
        self.delay = self.backoff_first
        self.outage_since: float | None = None
        self.sent = 0
        orphans = adopt_orphans(folder, self.journal.path, tag)
        for record in orphans:
            self._record(record["op"], record["args"], record["ts"])
        if orphans:
            printer(f"tracking: replaying {len(orphans)} records a previous run left in {folder}")
        self._drain()

    # -- the Tracker protocol ------------------------------------------------------------
    def start_sweep(self, *args: Any) -> None:
        self._call("start_sweep", args)

    def start_cell(self, *args: Any) -> None:
        self._call("start_cell", args)

    def log_stage(self, *args: Any) -> None:
        self._call("log_stage", args)

    def log_cell_metrics(self, *args: Any) -> None:
        self._call("log_cell_metrics", args)

    def log_live(self, *args: Any) -> None:
        self._call("log_live", args)

    def log_failure(self, *args: Any) -> None:
        self._call("log_failure", args)  # the traceback file's path travels as text

    def log_dataset(self, *args: Any) -> None:
        self._call("log_dataset", args)

    def log_files(self, *args: Any) -> None:
        self._call("log_files", args)

    def log_sweep_summary(self, *args: Any) -> None:
        self._call("log_sweep_summary", args)

    def finish_cell(self, *args: Any) -> None:
        self._call("finish_cell", args)

    def finish_sweep(self, *args: Any) -> None:
        self._call("finish_sweep", args)
        self.close()

    # -- queue ---------------------------------------------------------------------------
    def _record(self, op: str, args: Any, ts: int) -> None:
        self.seq += 1
        record = {"seq": self.seq, "op": op, "args": json.loads(json.dumps(list(args), default=str)), "ts": ts}
        self.journal.append(record)
        self.pending.append(record)

    def _call(self, op: str, args: tuple) -> None:
        self._record(op, args, int(time.time() * 1000))
        self._drain()

    def _apply(self, record: dict) -> None:
        with file_lock(self.lock_path) if self.lock_path else nullcontext():
            if self.inner is None:
                self.inner = self.connect()  # under the lock: MLflow's schema is created once
            elif self.lock_path:
                self.inner.resync()  # another driver may have logged since
            self.inner.now_ms = lambda: record["ts"]
            getattr(self.inner, record["op"])(*record["args"])

    def _drain(self) -> bool:
        """Send queued records in order; False if the server is unreachable (retried later)."""
        if time.time() < self.next_try:
            return False
        while self.pending:
            record = self.pending[0]
            try:
                self._apply(record)
            except Exception as err:
                if not is_unreachable(err):
                    raise
                self._unreachable(err)
                return False
            self.pending.popleft()
            self.journal.append({"done": record["seq"]})
            self.sent += 1
        if self.outage_since is not None:
            self.printer(f"tracking: server back after {time.time() - self.outage_since:.0f} s; "
                         f"queued records flushed")
            self.outage_since = None
        self.delay = self.backoff_first
        return True

    def _unreachable(self, err: Exception) -> None:
        if self.inner is not None:
            self.inner.resync()  # the failed request may have arrived: read the truth next time
        if self.outage_since is None:
            self.outage_since = time.time()
            first = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
            self.printer(f"warning: tracking server unreachable ({first}); the sweep goes on, its records "
                         f"queue in memory and in {self.journal.path}, retried with backoff")
        self.next_try = time.time() + self.delay
        self.delay = min(self.delay * 2, self.backoff_max)

    def close(self) -> None:
        """Wait up to `flush_wait_s` for the server; leave what is unsent in the journal."""
        deadline = time.time() + self.flush_wait_s
        while self.pending and time.time() < deadline:
            time.sleep(max(0.0, min(self.next_try - time.time(), deadline - time.time())))
            self._drain()
        if self.pending:
            self.printer(f"warning: tracking server still unreachable; {len(self.pending)} records kept in "
                         f"{self.journal.path}: the next run on this store sends them")
        self.journal.close(delete=not self.pending)
