"""Training checkpoints: which files a run keeps, which one a run resumes from, and a run
killed between two checkpoints that resumes to the uninterrupted run's result."""

from __future__ import annotations

import pytest
import torch

from opal_pipeline.rl.checkpoints import CheckpointFolder, TrainerCheckpoint, read_checkpoint
from opal_pipeline.rl.registry import make_algorithm
from opal_pipeline.rl.trainer import train


def checkpoint(step: int) -> TrainerCheckpoint:
    return TrainerCheckpoint(step=step, algorithm={"w": torch.full((3,), float(step))},
                             minibatch_rng=torch.Generator().manual_seed(step).get_state(),
                             series=[{"step": 10.0, "loss": 0.5}], window_sums={"loss": 1.5},
                             window_counts={"loss": 3})


def test_round_trip_and_what_is_kept(tmp_path):
    folder = CheckpointFolder(tmp_path, every=10)
    folder.save(checkpoint(10))
    folder.save(checkpoint(20), end=True)
    folder.save(checkpoint(30))
    folder.save(checkpoint(40))
    # Older periodic checkpoints go; end checkpoints stay (a longer run starts from them).
    assert [step for step, _ in folder.steps()] == [20, 40]
    back = folder.latest(at_most=39)
    assert back.step == 20 and torch.equal(back.algorithm["w"], torch.full((3,), 20.0))
    assert back.series == [{"step": 10.0, "loss": 0.5}]
    assert back.window_sums == {"loss": 1.5} and back.window_counts == {"loss": 3}
    assert torch.equal(back.minibatch_rng, torch.Generator().manual_seed(20).get_state())
    assert folder.latest(at_most=40).step == 40
    assert folder.latest(at_most=19) is None
    assert CheckpointFolder(tmp_path / "absent").latest(at_most=10**9) is None


def test_due_and_bad_arguments(tmp_path):
    assert CheckpointFolder(tmp_path, every=5).due(10) and not CheckpointFolder(tmp_path, every=5).due(11)
    assert not CheckpointFolder(tmp_path).due(10)  # None: end checkpoints only
    with pytest.raises(ValueError, match="'every' must be a positive int"):
        CheckpointFolder(tmp_path, every=0)


def test_a_broken_file_is_named_and_strays_are_cleaned(tmp_path):
    folder = CheckpointFolder(tmp_path)
    (tmp_path / "step-0000000050.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(ValueError, match=r"step-0000000050\.safetensors: not a training checkpoint"):
        folder.latest(at_most=100)
    stray = tmp_path / ".step-0000000060.safetensors.abc.tmp"  # a write that was killed
    stray.write_bytes(b"partial")
    folder.save(checkpoint(70))
    assert not stray.exists()
    with pytest.raises(ValueError, match="not a training checkpoint"):
        read_checkpoint(tmp_path / "step-0000000050.safetensors")


class Killed(Exception):
    pass


def test_a_killed_run_resumes_from_its_last_periodic_checkpoint(mixed_problem, tmp_path):
    dataset, rewards, _ = mixed_problem

    def bc():
        return make_algorithm("bc", dataset.obs_dim, dataset.act_dim, {}, seed=0)

    straight = bc()
    series_straight = train(straight, dataset, rewards, n_updates=100, batch_size=32, seed=1, log_every=30)

    folder = CheckpointFolder(tmp_path, every=25)
    doomed = bc()
    update, calls = doomed.update, [0]

    def dies_at_update_60(batch):
        calls[0] += 1
        if calls[0] == 60:
            raise Killed
        return update(batch)

    doomed.update = dies_at_update_60
    with pytest.raises(Killed):
        train(doomed, dataset, rewards, n_updates=100, batch_size=32, seed=1, log_every=30, checkpoints=folder)
    resume = folder.latest(at_most=100)
    assert resume.step == 50 and [s for s, _ in folder.steps()] == [50]

    again = bc()
    again.load_state_dict(resume.algorithm)
    series = train(again, dataset, rewards, n_updates=100, batch_size=32, seed=1, log_every=30,
                   checkpoints=folder, resume=resume)
    assert series == series_straight
    assert [s for s, _ in folder.steps()] == [100]  # the run's end checkpoint
    for key, value in straight.state_dict().items():
        assert torch.equal(value, again.state_dict()[key]), key


def test_resume_past_the_run_is_refused(mixed_problem):
    dataset, rewards, _ = mixed_problem
    algo = make_algorithm("bc", dataset.obs_dim, dataset.act_dim, {}, seed=0)
    with pytest.raises(ValueError, match="cannot resume from step 200 of a 100-update run"):
        train(algo, dataset, rewards, n_updates=100, batch_size=8, seed=0, resume=checkpoint(200))
