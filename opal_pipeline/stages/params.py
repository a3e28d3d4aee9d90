"""Typed stage params: each stage declares what it reads, and which of it its key hashes.

Every `StageDef` names a frozen dataclass deriving from `StageParams`; `orchestration/dag.py`
builds one per node and the stage receives it as ``ctx.params``. A node's key hashes
`key_fields()`: every field, except

- fields declared with `not_keyed(...)`: settings that change how a stage runs or what it
  logs, never what it computes (the policy's `log_every`, the reward's `threads`);
- fields declared with `keyed_when_set(...)` while they are None: variants that older keys
  never held (a supervisor's digest, a labels file), so the keys of runs without them stay
  as they were.

`tests/stages/test_params.py` walks every stage: each keyed field changes the key, each
unkeyed one does not, and nothing outside the params (threads, run options) does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from opal_pipeline.config.validate import as_dict

KEYED = "keyed"
WHEN_SET = "keyed_when_set"


def not_keyed(default: Any) -> Any:
    """A field the stage reads that does not change its output: left out of the key."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata={KEYED: False})
    return field(default=default, metadata={KEYED: False})


def keyed_when_set(default: Any = None) -> Any:
    """A variant field: in the key when it is not None, absent from it (as in older keys) when None."""
    return field(default=default, metadata={WHEN_SET: True})


@dataclass(frozen=True)
class StageParams:
    """Base of every stage's params (a frozen dataclass)."""

    def key_fields(self) -> dict[str, Any]:
        """The JSON-able params a node's key hashes (and its manifest records)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not f.metadata.get(KEYED, True) or (f.metadata.get(WHEN_SET) and value is None):
                continue
            out[f.name] = as_dict(value)
        return out

    @classmethod
    def keyed_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get(KEYED, True))

    @classmethod
    def unkeyed_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get(KEYED, True))
