"""The transition dataset: one in-memory layout and one Parquet schema.

Every dataset in opal-pipe, generated or ingested, is a flat table of N transitions:

=====================  ==========================  =========================================
column                 Arrow type                  meaning
=====================  ==========================  =========================================
``observations``       fixed_size_list<float32>[D] state s_t, shape (N, D)
``actions``            fixed_size_list<float32>[A] action a_t, shape (N, A)
``next_observations``  fixed_size_list<float32>[D] state s_{t+1}, shape (N, D)
``terminals``          bool                        s_{t+1} is terminal (no bootstrapping)
``timeouts``           bool                        the run was cut after this step
                                                   (time limit or a new goal), not terminal
``episode_ids``        int64                       physical episode: contiguous dynamics
``segment_ids``        int64                       sub-run inside an episode (e.g. one goal)
``gt_rewards``         float32                     ground-truth reward r(s_t, a_t, s_{t+1});
                                                   used only by the oracle, baselines and
                                                   metrics, never by the reward learner
=====================  ==========================  =========================================

Rows are in time order inside each episode; snippets never cross an episode boundary.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

VECTOR_COLUMNS = ("observations", "actions", "next_observations")
SCALAR_COLUMNS = {
    "terminals": (pa.bool_(), np.bool_),
    "timeouts": (pa.bool_(), np.bool_),
    "episode_ids": (pa.int64(), np.int64),
    "segment_ids": (pa.int64(), np.int64),
    "gt_rewards": (pa.float32(), np.float32),
}


class DatasetError(ValueError):
    """A dataset file or array that does not match the schema; the message names the field."""


@dataclass(frozen=True)
class TransitionDataset:
    """N transitions; see the module docstring for every field's meaning.

    observations, next_observations: (N, D) float32; actions: (N, A) float32;
    terminals, timeouts: (N,) bool; episode_ids, segment_ids: (N,) int64;
    gt_rewards: (N,) float32.
    """

    observations: np.ndarray
    actions: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    episode_ids: np.ndarray
    segment_ids: np.ndarray
    gt_rewards: np.ndarray

    def __post_init__(self) -> None:
        validate_arrays(self, source="<arrays>")

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    def episode_ends(self) -> np.ndarray:
        """(N,) bool: True at the last row of each episode (where the dynamics break)."""
        ends = np.zeros(len(self), dtype=bool)
        ends[-1] = True
        ends[:-1] = self.episode_ids[1:] != self.episode_ids[:-1]
        return ends


def validate_arrays(data: TransitionDataset, source: str) -> None:
    """Raise DatasetError naming `source` and the field if shapes, dtypes or values are off."""
    n = data.observations.shape[0] if data.observations.ndim >= 1 else -1
    if n <= 0:
        raise DatasetError(f"{source}: field 'observations' is empty; expected at least 1 row")
    for name in VECTOR_COLUMNS:
        arr = getattr(data, name)
        if arr.ndim != 2:
            raise DatasetError(f"{source}: field '{name}' has shape {arr.shape}; expected (N, dim)")
        if arr.shape[0] != n:
            raise DatasetError(
                f"{source}: field '{name}' has {arr.shape[0]} rows; expected {n} like 'observations'"
            )
        if arr.dtype != np.float32:
            raise DatasetError(f"{source}: field '{name}' has dtype {arr.dtype}; expected float32")
        if not np.isfinite(arr).all():
            bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
            raise DatasetError(f"{source}: field '{name}' has NaN or infinite values (first at row {bad})")
    if data.next_observations.shape[1] != data.observations.shape[1]:
        raise DatasetError(
            f"{source}: field 'next_observations' has dim {data.next_observations.shape[1]}; "
            f"expected {data.observations.shape[1]} like 'observations'"
        )
    for name, (_, dtype) in SCALAR_COLUMNS.items():
        arr = getattr(data, name)
        if arr.shape != (n,):
            raise DatasetError(f"{source}: field '{name}' has shape {arr.shape}; expected ({n},)")
        if arr.dtype != dtype:
            raise DatasetError(f"{source}: field '{name}' has dtype {arr.dtype}; expected {np.dtype(dtype)}")
    if not np.isfinite(data.gt_rewards).all():
        raise DatasetError(f"{source}: field 'gt_rewards' has NaN or infinite values")


def to_table(data: TransitionDataset) -> pa.Table:
    """The dataset as an Arrow table with the documented schema."""
    columns = {}
    for name in VECTOR_COLUMNS:
        arr = getattr(data, name)
        flat = pa.array(arr.reshape(-1), type=pa.float32())
        columns[name] = pa.FixedSizeListArray.from_arrays(flat, arr.shape[1])
    for name, (arrow_type, _) in SCALAR_COLUMNS.items():
        columns[name] = pa.array(getattr(data, name), type=arrow_type)
    return pa.table(columns)


def from_table(table: pa.Table, source: str) -> TransitionDataset:
    """Arrays from an Arrow table; DatasetError naming `source` and the field if it is off."""
    missing = [c for c in (*VECTOR_COLUMNS, *SCALAR_COLUMNS) if c not in table.column_names]
    if missing:
        raise DatasetError(
            f"{source}: missing column(s) {missing}; expected the columns "
            f"{list(VECTOR_COLUMNS) + list(SCALAR_COLUMNS)}"
        )
    arrays = {}
    for name in VECTOR_COLUMNS:
        column = table.column(name).combine_chunks()
        if not pa.types.is_fixed_size_list(column.type) or column.type.value_type != pa.float32():
            raise DatasetError(
                f"{source}: column '{name}' has type {column.type}; expected fixed_size_list<float32>"
            )
        width = column.type.list_size
        arrays[name] = np.array(column.flatten().to_numpy(zero_copy_only=False)).reshape(-1, width)
    for name, (arrow_type, dtype) in SCALAR_COLUMNS.items():
        column = table.column(name)
        if column.type != arrow_type:
            raise DatasetError(f"{source}: column '{name}' has type {column.type}; expected {arrow_type}")
        arrays[name] = np.array(column.to_numpy(zero_copy_only=False), dtype=dtype)
    try:
        return TransitionDataset(**arrays)
    except DatasetError as err:
        raise DatasetError(str(err).replace("<arrays>", source)) from None


def write_parquet(data: TransitionDataset, path: Path) -> None:
    """Write `data` to `path` (the caller makes the write atomic)."""
    pq.write_table(to_table(data), path, compression="zstd", row_group_size=262_144)


def read_parquet(path: Path) -> TransitionDataset:
    """Read and validate a dataset; DatasetError naming the file for truncated or off files."""
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise DatasetError(f"{path}: not a readable Parquet file ({err})") from None
    return from_table(table, source=str(path))
