"""The shared tester every registered offline RL algorithm must pass (d3rlpy's algo_tester).

Adding an algorithm to ``opal_pipeline.rl.registry.ALGORITHMS`` adds it here. On a tiny
solvable problem (2-d obs; reward -||a - expert(s)||^2; half the data near-expert) a few
hundred updates must lower the loss and move act() towards the expert; a safetensors round
trip must give identical actions and identical further training; same seed, same result.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from opal_pipeline.rl.base import Batch, DatasetTensors, OfflineAlgorithm
from opal_pipeline.rl.checkpoints import CheckpointFolder
from opal_pipeline.rl.registry import ALGORITHMS, make_algorithm
from opal_pipeline.rl.trainer import train

NAMES = sorted(ALGORITHMS)
N_UPDATES = 300
BATCH = 64

# The Q-learning algorithms evaluate their critics on many sampled actions per state, which is
# costly at their default widths ((256, 256), VAEs (750, 750)); on the 2-d tiny problem they
# train with (64, 64) networks so that each test stays under ~10 s single-threaded. Their
# defaults are still built, acted with, updated and state-checked (protocol, default-update
# and load tests). Algorithms not listed train at their defaults.
SMALL = (64, 64)
TRAIN_CONFIGS = {
    "bcq": {"actor_hidden": SMALL, "critic_hidden": SMALL, "vae_hidden": SMALL},
    "bear": {"actor_hidden": SMALL, "critic_hidden": SMALL, "vae_hidden": SMALL},
    "cql": {"actor_hidden": SMALL, "critic_hidden": SMALL},
}


def make(name, obs_dim, act_dim, seed):
    """The algorithm as the learning tests train it (TRAIN_CONFIGS overrides, else defaults)."""
    return make_algorithm(name, obs_dim, act_dim, TRAIN_CONFIGS.get(name, {}), seed=seed)


def fit(name, problem, seed=0, n_updates=N_UPDATES, algo=None, train_seed=1):
    dataset, rewards, _ = problem
    algo = algo or make(name, dataset.obs_dim, dataset.act_dim, seed=seed)
    series = train(algo, dataset, rewards, n_updates=n_updates, batch_size=BATCH,
                   seed=train_seed, log_every=50)
    return algo, series


def expert_error(algo, held_out, expert):
    return float(((algo.act(held_out) - expert(held_out)) ** 2).sum(axis=1).mean())


@pytest.mark.parametrize("name", NAMES)
def test_follows_the_protocol(name, mixed_problem):
    dataset, _, held_out = mixed_problem
    algo = make_algorithm(name, dataset.obs_dim, dataset.act_dim, {}, seed=0)
    assert isinstance(algo, OfflineAlgorithm)
    actions = algo.act(held_out[:5])
    assert actions.shape == (5, dataset.act_dim) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= 1.0)
    with pytest.raises(ValueError, match="act"):
        algo.act(np.zeros((5, dataset.obs_dim + 1), dtype=np.float32))


@pytest.mark.parametrize("name", NAMES)
def test_updates_lower_loss_and_approach_the_expert(name, mixed_problem, expert):
    _, _, held_out = mixed_problem
    fresh = make(name, 2, 2, seed=0)
    before = expert_error(fresh, held_out, expert)
    algo, series = fit(name, mixed_problem)
    assert series[-1]["step"] == N_UPDATES and len(series) == N_UPDATES // 50
    assert all(np.isfinite(v) for row in series for v in row.values())
    assert series[-1]["loss"] < series[0]["loss"]
    assert expert_error(algo, held_out, expert) < 0.6 * before


@pytest.mark.parametrize("name", NAMES)
def test_default_config_updates(name):
    """Defaults at HalfCheetah sizes (17-d obs, 6-d actions): finite updates, in-range actions."""
    gen = torch.Generator().manual_seed(0)

    def randn(*shape):
        return torch.randn(*shape, generator=gen)

    def uniform_actions(n):
        return torch.rand(n, 6, generator=gen) * 2 - 1

    algo = make_algorithm(name, 17, 6, {}, seed=0)
    ends = torch.arange(64) % 16 == 15
    algo.prepare(DatasetTensors(
        observations=randn(64, 17), actions=uniform_actions(64), rewards=randn(64),
        next_observations=randn(64, 17), terminals=torch.zeros(64, dtype=torch.bool),
        timeouts=ends, episode_ends=ends, next_is_following=torch.zeros(64, dtype=torch.bool),
    ))
    for _ in range(2):
        batch = Batch(
            observations=randn(16, 17), actions=uniform_actions(16), rewards=randn(16),
            next_observations=randn(16, 17),
            terminals=(torch.rand(16, generator=gen) < 0.5).float(),
            extras={"returns": randn(16), "advantages": randn(16)},
        )
        metrics = algo.update(batch)
    assert "loss" in metrics
    assert all(isinstance(v, float) and np.isfinite(v) for v in metrics.values())
    actions = algo.act(np.random.default_rng(0).standard_normal((8, 17)).astype(np.float32))
    assert actions.shape == (8, 6) and np.all(np.abs(actions) <= 1.0)


@pytest.mark.parametrize("name", NAMES)
def test_safetensors_round_trip(name, mixed_problem, tmp_path):
    dataset, rewards, held_out = mixed_problem
    algo, _ = fit(name, mixed_problem, n_updates=100)
    state = algo.state_dict()
    assert all(torch.is_tensor(v) and v.is_contiguous() for v in state.values())
    save_file(state, tmp_path / "algo.safetensors")

    other = make(name, dataset.obs_dim, dataset.act_dim, seed=123)
    assert not np.array_equal(other.act(held_out), algo.act(held_out))
    other.load_state_dict(load_file(tmp_path / "algo.safetensors"))
    np.testing.assert_array_equal(other.act(held_out), algo.act(held_out))

    # Optimiser state and counters came along: further training is identical too.
    _, series_a = fit(name, mixed_problem, n_updates=60, algo=algo, train_seed=7)
    _, series_b = fit(name, mixed_problem, n_updates=60, algo=other, train_seed=7)
    assert series_a == series_b
    np.testing.assert_array_equal(other.act(held_out), algo.act(held_out))


@pytest.mark.parametrize("name", NAMES)
def test_load_rejects_wrong_state(name, mixed_problem):
    algo = make_algorithm(name, 2, 2, {}, seed=0)
    state = algo.state_dict()
    with pytest.raises(ValueError, match="missing"):
        algo.load_state_dict({k: v for k, v in list(state.items())[1:]})
    wider = make_algorithm(name, 3, 2, {}, seed=0)
    with pytest.raises(ValueError, match="shape"):
        wider.load_state_dict(state)


@pytest.mark.parametrize("name", NAMES)
def test_deterministic_given_seeds(name, mixed_problem):
    _, _, held_out = mixed_problem
    a, series_a = fit(name, mixed_problem, seed=3, n_updates=100)
    b, series_b = fit(name, mixed_problem, seed=3, n_updates=100)
    assert series_a == series_b
    np.testing.assert_array_equal(a.act(held_out), b.act(held_out))
    c, _ = fit(name, mixed_problem, seed=4, n_updates=100)
    assert not np.array_equal(a.act(held_out), c.act(held_out))


@pytest.mark.parametrize("name", NAMES)
def test_resumed_training_equals_uninterrupted(name, mixed_problem, tmp_path):
    """A run stopped at update 70 (its end checkpoint: mid-window, for AWR mid-iteration) and
    resumed to 130 ends with the weights, optimiser state and metric series of one 130-update run."""
    dataset, rewards, _ = mixed_problem
    straight, series_straight = fit(name, mixed_problem, n_updates=130)

    folder = CheckpointFolder(tmp_path / "checkpoints")
    first = make(name, dataset.obs_dim, dataset.act_dim, seed=0)
    train(first, dataset, rewards, n_updates=70, batch_size=BATCH, seed=1, log_every=50, checkpoints=folder)
    resume = folder.latest(at_most=130)
    assert resume is not None and resume.step == 70
    resumed = make(name, dataset.obs_dim, dataset.act_dim, seed=0)
    resumed.load_state_dict(resume.algorithm)
    series_resumed = train(resumed, dataset, rewards, n_updates=130, batch_size=BATCH, seed=1,
                           log_every=50, checkpoints=folder, resume=resume)

    assert series_resumed == series_straight
    a, b = straight.state_dict(), resumed.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key
