"""Stacked training (rl/stacked.py) equals P single-policy runs, policy by policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from opal_pipeline.rl.awr import PAPER_PARAMS
from opal_pipeline.rl.registry import make_algorithm
from opal_pipeline.rl.stacked import STACKABLE, estimate_group_bytes, train_stacked
from opal_pipeline.rl.trainer import minibatch_seed, train

SMALL = [32, 32]
CASES = {
    "awr-opal": ("awr", {"actor_hidden": SMALL, "critic_hidden": SMALL, "refresh_period": 25}),
    "awr-paper": ("awr", {**PAPER_PARAMS, "actor_hidden": SMALL, "critic_hidden": SMALL,
                          "critic_steps": 15, "actor_steps": 20}),
    "awr-learn-std": ("awr", {"actor_hidden": SMALL, "critic_hidden": SMALL, "learn_std": True}),
    "bc": ("bc", {"actor_hidden": SMALL}),
    "iql": ("iql", {"actor_hidden": SMALL, "critic_hidden": SMALL, "value_hidden": SMALL,
                    "schedule_steps": 70}),
}
SEEDS = [0, 7, 3]
N_UPDATES = 70


def policy_rewards(rewards: np.ndarray) -> np.ndarray:
    """(3, N): the problem's reward, its negative, a shifted scaled copy."""
    return np.stack([rewards, -rewards, 0.5 * rewards + 0.1]).astype(np.float32)


@pytest.mark.parametrize("case", sorted(CASES))
def test_stacked_policies_match_single_runs(case, mixed_problem):
    algorithm, params = CASES[case]
    dataset, rewards, held_out = mixed_problem
    all_rewards = policy_rewards(rewards)
    results = train_stacked(algorithm, params, dataset, all_rewards, SEEDS, n_updates=N_UPDATES,
                            batch_size=32, log_every=35)
    for i, seed in enumerate(SEEDS):
        single = make_algorithm(algorithm, 2, 2, params, seed)
        history = train(single, dataset, all_rewards[i], n_updates=N_UPDATES, batch_size=32,
                        seed=minibatch_seed(seed), log_every=35)
        expected = single.state_dict()
        assert set(results[i].state) == set(expected)
        for key, value in expected.items():
            got = results[i].state[key]
            assert got.shape == value.shape and got.dtype == value.dtype, key
            if value.is_floating_point():
                torch.testing.assert_close(got, value, rtol=2e-4, atol=2e-5, msg=f"{case} policy {i} {key}")
            else:
                assert torch.equal(got, value), key
        assert [r.keys() for r in results[i].history] == [r.keys() for r in history]
        for got_row, row in zip(results[i].history, history):
            for key, value in row.items():
                assert got_row[key] == pytest.approx(value, rel=1e-3, abs=1e-5), (case, i, key)
        loaded = make_algorithm(algorithm, 2, 2, params, seed)
        loaded.load_state_dict(results[i].state)
        np.testing.assert_allclose(loaded.act(held_out), single.act(held_out), rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("case", sorted(CASES))
def test_a_stacked_group_on_cuda_matches_the_cpu_group(case, mixed_problem):
    """rl.device auto puts a stacked group on the GPU: same minibatches (drawn on the CPU
    generators), same policies up to float32 rounding of other GEMM kernels; states come back on
    the CPU."""
    algorithm, params = CASES[case]
    dataset, rewards, _ = mixed_problem
    runs = {device: train_stacked(algorithm, params, dataset, policy_rewards(rewards), SEEDS,
                                  n_updates=N_UPDATES, batch_size=32, log_every=35, device=device)
            for device in ("cpu", "cuda")}
    for on_cpu, on_gpu in zip(runs["cpu"], runs["cuda"]):
        for key, value in on_cpu.state.items():
            assert on_gpu.state[key].device.type == "cpu", key
            if value.is_floating_point():
                torch.testing.assert_close(on_gpu.state[key], value, rtol=1e-3, atol=1e-4, msg=f"{case} {key}")


def test_one_policy_is_the_single_run(mixed_problem):
    dataset, rewards, _ = mixed_problem
    params = {"actor_hidden": SMALL, "critic_hidden": SMALL}
    (result,) = train_stacked("awr", params, dataset, rewards[None], [5], n_updates=30,
                              batch_size=16, log_every=30)
    single = make_algorithm("awr", 2, 2, params, 5)
    train(single, dataset, rewards, n_updates=30, batch_size=16, seed=minibatch_seed(5), log_every=30)
    for key, value in single.state_dict().items():
        torch.testing.assert_close(result.state[key].to(value.dtype), value, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("algorithm, fields, with_rewards", [
    ("bc", ("observations", "actions"), False),
    ("awr", ("observations", "actions"), False),
    ("iql", ("observations", "actions", "next_observations", "terminals"), True),
])
def test_transitions_are_not_copied_per_policy(mixed_problem, monkeypatch, algorithm, fields, with_rewards):
    """The batch drawer gathers from one shared copy of the rows for all policies, and only the
    fields the algorithm reads (AWR and BC never read next observations, terminals or rewards)."""
    from opal_pipeline.rl.stacked_batches import BatchDrawer

    dataset, rewards, _ = mixed_problem
    seen = []
    original = BatchDrawer.__init__

    def spy(self, rows, rewards_t, seeds, batch_size, device):
        seen.append(({k: v.shape for k, v in rows.items()}, None if rewards_t is None else rewards_t.shape))
        original(self, rows, rewards_t, seeds, batch_size, device)

    monkeypatch.setattr(BatchDrawer, "__init__", spy)
    params = {"actor_hidden": SMALL, "critic_hidden": SMALL} if algorithm == "awr" else {"actor_hidden": SMALL}
    train_stacked(algorithm, params, dataset, policy_rewards(rewards), SEEDS, n_updates=2, batch_size=8, log_every=1)
    shapes = {"observations": (len(dataset), 2), "actions": (len(dataset), 2),
              "next_observations": (len(dataset), 2), "terminals": (len(dataset),)}
    assert seen == [({k: shapes[k] for k in fields}, (len(SEEDS), len(dataset)) if with_rewards else None)]


def test_a_batch_leaves_unread_fields_out(mixed_problem):
    """Fields a drawer was not given are None in its batches (reading one fails loudly), and the
    fields it gathers are the same rows as a drawer given every field draws."""
    from opal_pipeline.rl.base import DatasetTensors
    from opal_pipeline.rl.stacked_batches import BatchDrawer

    dataset, rewards, _ = mixed_problem
    data = DatasetTensors.from_dataset(dataset, rewards)
    rows = {"observations": data.observations, "actions": data.actions,
            "next_observations": data.next_observations, "terminals": data.terminals.float()}
    r = torch.from_numpy(policy_rewards(rewards))
    every = BatchDrawer(rows, r, SEEDS, 8, torch.device("cpu"))
    read = BatchDrawer({k: rows[k] for k in ("observations", "actions")}, None, SEEDS, 8, torch.device("cpu"))
    for _ in range(3):
        a, b = every.draw(), read.draw()
        assert b.next_observations is None and b.terminals is None and b.rewards is None
        assert torch.equal(a.observations, b.observations) and torch.equal(a.actions, b.actions)


def test_bad_input_is_named(mixed_problem):
    dataset, rewards, _ = mixed_problem
    with pytest.raises(ValueError, match="cannot be stacked"):
        train_stacked("bear", {}, dataset, rewards[None], [0], n_updates=1, batch_size=4, log_every=1)
    with pytest.raises(ValueError, match=r"expected \(2, 2000\)"):
        train_stacked("bc", {}, dataset, rewards[None], [0, 1], n_updates=1, batch_size=4, log_every=1)
    bad = rewards[None].copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        train_stacked("bc", {}, dataset, bad, [0], n_updates=1, batch_size=4, log_every=1)
    with pytest.raises(ValueError, match="n_updates"):
        train_stacked("bc", {}, dataset, rewards[None], [0], n_updates=0, batch_size=4, log_every=1)


def test_group_bytes_grow_with_policies_and_rows():
    assert {"awr", "bc", "iql"} <= STACKABLE
    small = estimate_group_bytes("awr", PAPER_PARAMS, 4, 2, 7, 50_000, 256)
    assert estimate_group_bytes("awr", PAPER_PARAMS, 4, 2, 21, 50_000, 256) > 2.5 * small - 50_000 * 40
    big = estimate_group_bytes("awr", {}, 17, 6, 21, 1_000_000, 256)
    assert big > 21 * 1_000_000 * 4 * 6  # at least rewards, returns, advantages, values per policy
