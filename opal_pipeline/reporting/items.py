"""One entry of a report: a file it wrote, or a note saying what could not be drawn and why."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Item:
    section: str  # e.g. "learning curves"
    title: str
    path: Path | None = None  # None: not produced (see note)
    note: str = ""

    @property
    def missing(self) -> bool:
        return self.path is None


def slug(*parts: object) -> str:
    """A file-name-safe stem from parts: ('queries', 'maze2d-umaze', 'random') -> 'queries_maze2d-umaze_random'."""
    text = "_".join(str(p) for p in parts if p not in (None, ""))
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in text)
