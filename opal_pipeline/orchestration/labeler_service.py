"""The labeler behind the reward stage: one object that answers queries for any dataset.

`LabelerService` runs as a Ray actor (or in-process for the serial executor); the reward
stage talks to it through `LabelerProxy`, which implements the plain `Labeler` interface.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from opal_pipeline.data.schema import read_parquet
from opal_pipeline.preference.labelers import Labeler, OracleLabeler, Query


class LabelerService:
    """Answers queries on the dataset at `dataset_path` with the synthetic oracle."""

    def __init__(self) -> None:
        self._oracles: dict[str, OracleLabeler] = {}

    def label(self, dataset_path: str, queries: Sequence[Query]) -> list[float | None]:
        oracle = self._oracles.get(dataset_path)
        if oracle is None:
            oracle = OracleLabeler(read_parquet(Path(dataset_path)).gt_rewards)
            self._oracles[dataset_path] = oracle
        return oracle.label(queries)


class LabelerProxy:
    """A `Labeler` bound to one dataset; `call(dataset_path, queries)` reaches the service."""

    def __init__(self, call: Callable[[str, Sequence[Query]], list[float | None]], dataset_path: Path):
        self.call = call
        self.dataset_path = str(dataset_path)

    def label(self, queries: Sequence[Query]) -> list[float | None]:
        return self.call(self.dataset_path, list(queries))


def proxy_factory(call: Callable[[str, Sequence[Query]], list[float | None]]) -> Callable[[Path, dict[str, Any]], Labeler]:
    """labeler_for(dataset_path, params) for StageContext."""
    return lambda dataset_path, params: LabelerProxy(call, dataset_path)
