"""A dataset with a learned reward, written as Parquet, D4RL HDF5 or a Minari dataset.

Every writer takes the TransitionDataset (N rows) and ``rewards`` (N,) float32, the relabel
stage's learned reward of each transition, and writes it as the format's reward:

``write_parquet_export(data, rewards, out, provenance)``
    opal-pipe's own schema (schema.py) plus a ``rewards`` column; ``gt_rewards`` is kept where
    the data has it; ``provenance`` goes into the file's metadata.
``write_d4rl(data, rewards, out)``
    One HDF5 file with D4RL's keys: ``observations`` (N, D), ``actions`` (N, A),
    ``next_observations`` (N, D), ``rewards`` (N,) float32, ``terminals``, ``timeouts`` (N,)
    bool.  D4RL readers end episodes at ``terminals | timeouts``, so the last row of an
    episode that is neither is written as a timeout.
``write_minari(data, rewards, root, dataset_id, env_id)``
    A Minari dataset written by the ``minari`` package under the datasets root ``root``
    (``MINARI_DATASETS_PATH=root minari.load_dataset(dataset_id)`` opens it).  Each run of rows
    whose states chain (``next_observations[t] == observations[t + 1]`` inside one episode)
    becomes one Minari episode: observations (T+1, D), actions (T, A), rewards, terminations
    = terminals, truncations = timeouts (its last step, when neither, is written truncated).
    ``env_id`` (a gymnasium id) becomes the dataset's env_spec; without one the spaces are
    unbounded float32 Boxes of the data's widths.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from opal_pipeline.data.schema import PROVENANCE_KEY, DatasetError, TransitionDataset, to_table
from opal_pipeline.store.atomic import atomic_output

FORMATS = ("minari", "d4rl", "parquet")


def _check(data: TransitionDataset, rewards: np.ndarray) -> np.ndarray:
    rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
    if rewards.shape != (len(data),):
        raise DatasetError(f"rewards: {rewards.shape[0]} values for {len(data)} transitions; expected one each")
    return rewards


def write_parquet_export(data: TransitionDataset, rewards: np.ndarray, out: Path,
                         provenance: dict[str, Any] | None = None) -> None:
    """opal-pipe's schema plus the learned ``rewards`` column (see the module docstring)."""
    import json

    table = to_table(data).append_column("rewards", pa.array(_check(data, rewards), pa.float32()))
    if provenance:
        table = table.replace_schema_metadata({PROVENANCE_KEY: json.dumps(provenance, sort_keys=True)})
    with atomic_output(out) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def episode_cut_rows(data: TransitionDataset) -> np.ndarray:
    """(N,) bool: True at a row after which the states stop chaining (an episode's last row,
    or a row whose next state is not the following row's state)."""
    cut = data.episode_ends().copy()
    cut[:-1] |= ~np.all(data.next_observations[:-1] == data.observations[1:], axis=1)
    return cut


def write_d4rl(data: TransitionDataset, rewards: np.ndarray, out: Path) -> None:
    """D4RL's keys in one HDF5 file (see the module docstring)."""
    import h5py

    rewards = _check(data, rewards)
    timeouts = data.timeouts | (episode_cut_rows(data) & ~data.terminals)
    with atomic_output(out) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("observations", data=data.observations)
            f.create_dataset("actions", data=data.actions)
            f.create_dataset("next_observations", data=data.next_observations)
            f.create_dataset("rewards", data=rewards)
            f.create_dataset("terminals", data=data.terminals)
            f.create_dataset("timeouts", data=timeouts)


def minari_episodes(data: TransitionDataset, rewards: np.ndarray) -> list[Any]:
    """The data as minari EpisodeBuffers, one per chaining run of rows (module docstring)."""
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rewards = _check(data, rewards)
    ends = np.flatnonzero(episode_cut_rows(data))
    episodes, start = [], 0
    for index, end in enumerate(ends):
        rows = slice(start, end + 1)
        truncations = data.timeouts[rows].copy()
        truncations[-1] |= not data.terminals[end]
        episodes.append(EpisodeBuffer(
            id=index, observations=np.concatenate([data.observations[rows], data.next_observations[end:end + 1]]),
            actions=data.actions[rows], rewards=rewards[rows], terminations=data.terminals[rows].copy(),
            truncations=truncations))
        start = end + 1
    return episodes


def write_minari(data: TransitionDataset, rewards: np.ndarray, root: Path, dataset_id: str,
                 env_id: str | None = None, description: str = "") -> Path:
    """A Minari dataset under `root` (module docstring); returns its folder. Refuses an
    existing dataset id; nothing is left behind on error."""
    import gymnasium
    import minari
    from minari.storage.datasets_root_dir import get_dataset_path

    root = Path(root).resolve()
    target = root / dataset_id
    if target.exists():
        raise FileExistsError(f"{target}: a Minari dataset '{dataset_id}' already exists under {root}")
    space = {"observation_space": gymnasium.spaces.Box(-np.inf, np.inf, (data.obs_dim,), np.float32),
             "action_space": gymnasium.spaces.Box(-np.inf, np.inf, (data.act_dim,), np.float32)}
    episodes = minari_episodes(data, rewards)
    with atomic_output(target, folder=True) as tmp_dataset:
        staging = tmp_dataset / "root"
        previous = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = str(staging)
        try:
            assert get_dataset_path(dataset_id).is_relative_to(staging)
            minari.create_dataset_from_buffers(
                dataset_id, episodes, env=env_id, eval_env=env_id, algorithm_name="opal-pipe relabel (learned reward)",
                description=description or "transitions relabelled with a reward learned by opal-pipe",
                author="opal-pipe", author_email="none", code_permalink="none",
                **({} if env_id else space))
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        for child in (staging / dataset_id).iterdir():
            os.replace(child, tmp_dataset / child.name)
        import shutil

        shutil.rmtree(staging)
    return target
