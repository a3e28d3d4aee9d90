"""The durable answer store: every answer a person gave, keyed by the pair's content hash.

SQLite in WAL mode with ``synchronous=FULL``: a commit returns only after the write-ahead log
is fsynced, so an answer the page reports as saved survives a killed labeler, sweep or
machine.  The key is ``pair_hash(dataset_sha, a, b, length)`` of the *unordered* pair, so the
same two snippets asked in either order (by any reward stage) share one answer; rows keep the
orientation in which the pair was first asked, and `lookup` flips the label for the other one.

Tables: ``answers`` (the current answer per pair) and ``events`` (an append-only audit log of
every answer and undo, never updated).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

SCHEMA = """
CREATE TABLE IF NOT EXISTS answers (
    hash TEXT PRIMARY KEY,
    dataset_sha TEXT NOT NULL,
    dataset_path TEXT NOT NULL,
    task TEXT NOT NULL,
    left_start INTEGER NOT NULL,
    right_start INTEGER NOT NULL,
    length INTEGER NOT NULL,
    label REAL,                 -- P(right preferred) in the stored orientation; NULL = skipped
    choice TEXT NOT NULL,       -- left | right | equal | skip, as the person saw it
    swapped INTEGER NOT NULL,   -- 1: the page showed right_start on the left
    round INTEGER NOT NULL,
    pair_id INTEGER NOT NULL,
    stage TEXT NOT NULL,
    answered_at REAL NOT NULL,
    seq INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    kind TEXT NOT NULL,         -- answer | undo
    hash TEXT NOT NULL,
    payload TEXT NOT NULL
);
"""


def pair_hash(dataset_sha: str, left_start: int, right_start: int, length: int) -> str:
    """sha256 of (dataset content, the two snippet starts in ascending order, length)."""
    a, b = sorted((int(left_start), int(right_start)))
    return hashlib.sha256(f"opal-pair:1:{dataset_sha}:{a}:{b}:{int(length)}".encode()).hexdigest()


def flip(label: float | None) -> float | None:
    """The same answer seen from the other orientation: P(left preferred)."""
    return None if label is None else 1.0 - float(label)


@dataclass(frozen=True)
class Answer:
    """One saved answer; `label` is P(right preferred) for (left_start, right_start)."""

    hash: str
    dataset_sha: str
    dataset_path: str
    task: str
    left_start: int
    right_start: int
    length: int
    label: float | None
    choice: str
    swapped: bool
    round: int
    pair_id: int
    stage: str
    answered_at: float
    seq: int = 0

    def label_for(self, left_start: int, right_start: int) -> float | None:
        """This answer as P(right preferred) for a query asked as (left_start, right_start)."""
        if (int(left_start), int(right_start)) == (self.left_start, self.right_start):
            return self.label
        if (int(right_start), int(left_start)) == (self.left_start, self.right_start):
            return flip(self.label)
        raise ValueError(f"answer {self.hash[:12]} is for ({self.left_start}, {self.right_start}), "
                         f"not ({left_start}, {right_start})")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class AnswerStore:
    """Thread-safe; one connection per store, writes serialized by a lock."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=30.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def get(self, key: str) -> Answer | None:
        with self._lock:
            row = self._db.execute(f"SELECT {_COLUMNS} FROM answers WHERE hash = ?", (key,)).fetchone()
        return None if row is None else _answer(row)

    def put(self, answer: Answer) -> Answer:
        """Save (or replace) the answer of `answer.hash`; durable when this returns."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                seq = self._db.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM answers").fetchone()[0]
                saved = Answer(**{**asdict(answer), "seq": int(seq)})
                values = asdict(saved)
                values["swapped"] = int(saved.swapped)
                self._db.execute(f"INSERT OR REPLACE INTO answers ({_COLUMNS}) VALUES ({_PLACEHOLDERS})",
                                 [values[c] for c in _COLUMN_NAMES])
                self._db.execute("INSERT INTO events (at, kind, hash, payload) VALUES (?, 'answer', ?, ?)",
                                 (time.time(), saved.hash, json.dumps(saved.to_json(), sort_keys=True)))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return saved

    def delete(self, key: str) -> Answer | None:
        """Remove the answer of `key` (an undo); returns what was removed."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                row = self._db.execute(f"SELECT {_COLUMNS} FROM answers WHERE hash = ?", (key,)).fetchone()
                if row is not None:
                    self._db.execute("DELETE FROM answers WHERE hash = ?", (key,))
                    self._db.execute("INSERT INTO events (at, kind, hash, payload) VALUES (?, 'undo', ?, '{}')",
                                     (time.time(), key))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return None if row is None else _answer(row)

    def all(self) -> list[Answer]:
        """Every saved answer, oldest first."""
        with self._lock:
            rows = self._db.execute(f"SELECT {_COLUMNS} FROM answers ORDER BY seq").fetchall()
        return [_answer(r) for r in rows]

    def count(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM answers").fetchone()[0])


_COLUMN_NAMES = [name for name in Answer.__dataclass_fields__]
_COLUMNS = ", ".join(_COLUMN_NAMES)
_PLACEHOLDERS = ", ".join("?" for _ in _COLUMN_NAMES)


def _answer(row: tuple) -> Answer:
    values = dict(zip(_COLUMN_NAMES, row))
    values["swapped"] = bool(values["swapped"])
    values["label"] = None if values["label"] is None else float(values["label"])
    return Answer(**values)
