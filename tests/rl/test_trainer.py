"""The training loop: prepare schedule, batch alignment, metric windows, input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from opal_pipeline.rl.base import Batch, DatasetTensors
from opal_pipeline.rl.trainer import train


class Recorder:
    """A fake algorithm that checks every batch row against the dataset it was prepared on."""

    def __init__(self, refresh_period: int) -> None:
        self.refresh_period = refresh_period
        self.prepared_at: list[int] = []
        self.updates = 0
        self.data: DatasetTensors | None = None

    def prepare(self, data):
        self.data = data
        self.prepared_at.append(self.updates)
        return {"row": torch.arange(len(data), dtype=torch.int64)}

    def update(self, batch: Batch):
        row = batch.extras["row"]
        assert torch.equal(batch.observations, self.data.observations[row])
        assert torch.equal(batch.actions, self.data.actions[row])
        assert torch.equal(batch.rewards, self.data.rewards[row])
        assert torch.equal(batch.next_observations, self.data.next_observations[row])
        assert torch.equal(batch.terminals, self.data.terminals[row].float())
        self.updates += 1
        return {"loss": float(self.updates)}


def test_prepare_schedule_alignment_and_windows(mixed_problem):
    dataset, rewards, _ = mixed_problem
    algo = Recorder(refresh_period=40)
    series = train(algo, dataset, rewards, n_updates=130, batch_size=16, seed=0, log_every=50)
    assert algo.prepared_at == [0, 40, 80, 120]
    assert [row["step"] for row in series] == [50, 100, 130]
    assert series[0]["loss"] == pytest.approx(np.mean(np.arange(1, 51)))
    assert series[-1]["loss"] == pytest.approx(np.mean(np.arange(101, 131)))


def test_prepare_once_when_period_is_zero(mixed_problem):
    dataset, rewards, _ = mixed_problem
    algo = Recorder(refresh_period=0)
    train(algo, dataset, rewards, n_updates=30, batch_size=8, seed=0, log_every=10)
    assert algo.prepared_at == [0]


def test_rewards_and_arguments_are_checked(mixed_problem):
    dataset, rewards, _ = mixed_problem
    with pytest.raises(ValueError, match="rewards has shape"):
        train(Recorder(0), dataset, rewards[:-1], n_updates=1, batch_size=1, seed=0)
    with pytest.raises(ValueError, match="finite"):
        bad = rewards.copy()
        bad[3] = np.nan
        train(Recorder(0), dataset, bad, n_updates=1, batch_size=1, seed=0)
    with pytest.raises(ValueError, match="batch_size"):
        train(Recorder(0), dataset, rewards, n_updates=1, batch_size=0, seed=0)


def test_next_is_following_marks_contiguous_rows(mixed_problem):
    dataset, rewards, _ = mixed_problem
    data = DatasetTensors.from_dataset(dataset, rewards)
    ends = dataset.episode_ends()
    np.testing.assert_array_equal(data.next_is_following.numpy(), ~ends)


def test_read_only_arrays_are_shared_without_warnings(mixed_problem, recwarn):
    dataset, rewards, _ = mixed_problem
    obs = dataset.observations.copy()
    obs.setflags(write=False)
    ro = type(dataset)(**{**dataset.__dict__, "observations": obs})
    data = DatasetTensors.from_dataset(ro, rewards)
    assert data.observations.data_ptr() == obs.ctypes.data
    assert not [w for w in recwarn if "not writable" in str(w.message)]
