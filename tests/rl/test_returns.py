"""TD(lambda) returns: the vectorised scan against a plain per-row loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from opal_pipeline.rl.returns import dataset_values, td_lambda_returns


def naive_returns(rewards, values, next_values, terminals, cuts, gamma, lam):
    """Peng et al.'s recursion, one row at a time, backwards."""
    n = len(rewards)
    out = np.zeros(n)
    for t in reversed(range(n)):
        if terminals[t]:
            out[t] = rewards[t]
        elif cuts[t]:
            out[t] = rewards[t] + gamma * next_values[t]
        else:
            out[t] = rewards[t] + gamma * ((1 - lam) * next_values[t] + lam * out[t + 1])
    return out


def random_flat_data(n, rng, terminal_rate=0.01, end_rate=0.02):
    rewards = rng.standard_normal(n).astype(np.float32)
    values = rng.standard_normal(n)
    terminals = rng.random(n) < terminal_rate
    cuts = rng.random(n) < end_rate
    cuts[-1] = True
    next_values = np.r_[values[1:], 0.0]  # contiguous inside a run
    breaks = terminals | cuts
    next_values[breaks] = rng.standard_normal(int(breaks.sum()))  # s' after a cut is not s_{t+1}
    return rewards, values, next_values, terminals, cuts


@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.9, 0.0), (0.99, 1.0), (0.0, 0.5), (1.0, 1.0)])
def test_matches_naive_loop(gamma, lam):
    rng = np.random.default_rng(0)
    args = random_flat_data(3000, rng)
    got = td_lambda_returns(*args, gamma=gamma, lam=lam)
    want = naive_returns(*args, gamma=gamma, lam=lam)
    assert got.dtype == np.float32 and got.shape == (3000,)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_one_long_continuing_episode_ignores_timeouts():
    """Maze layout: one 200k-row episode; timeouts (new waypoints) are not passed as cuts."""
    rng = np.random.default_rng(1)
    n = 200_000
    rewards = rng.random(n).astype(np.float32)
    values = rng.random(n) * 50
    next_values = np.r_[values[1:], 7.0]
    terminals = np.zeros(n, dtype=bool)
    cuts = np.zeros(n, dtype=bool)
    cuts[-1] = True
    got = td_lambda_returns(rewards, values, next_values, terminals, cuts, 0.99, 0.95)
    want = naive_returns(rewards, values, next_values, terminals, cuts, 0.99, 0.95)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_terminal_and_cut_cases_by_hand():
    # rows: 0 -> 1 (terminal) | 2 (cut, bootstrap 10)
    r = np.array([1.0, 2.0, 3.0], dtype=np.float32)
    v = np.array([5.0, 6.0, 0.0])
    nv = np.array([6.0, 99.0, 10.0])
    term = np.array([False, True, False])
    cuts = np.array([False, False, True])
    g = td_lambda_returns(r, v, nv, term, cuts, gamma=0.5, lam=0.5)
    g1 = 2.0
    g0 = 1.0 + 0.5 * (0.5 * 6.0 + 0.5 * g1)
    np.testing.assert_allclose(g, [g0, g1, 3.0 + 0.5 * 10.0], rtol=1e-6)


def test_last_row_must_break_and_shapes_are_checked():
    r = np.zeros(3, dtype=np.float32)
    z = np.zeros(3)
    f = np.zeros(3, dtype=bool)
    with pytest.raises(ValueError, match="last row"):
        td_lambda_returns(r, z, z, f, f, 0.99, 0.95)
    with pytest.raises(ValueError, match="'values'"):
        td_lambda_returns(r, np.zeros(2), z, f, f, 0.99, 0.95)


def test_dataset_values_reuses_next_row_and_counts_forwards():
    rng = np.random.default_rng(2)
    n = 1000
    obs_all = torch.from_numpy(rng.standard_normal((n + 1, 3)).astype(np.float32))
    obs, next_obs = obs_all[:-1].clone(), obs_all[1:].clone()
    ends = torch.zeros(n, dtype=torch.bool)
    ends[99::100] = True
    next_obs[ends] = torch.randn(int(ends.sum()), 3, generator=torch.Generator().manual_seed(0))
    terminals = torch.zeros(n, dtype=torch.bool)
    terminals[499] = True  # an end that is terminal needs no V(s')
    following = torch.zeros(n, dtype=torch.bool)
    following[:-1] = (next_obs[:-1] == obs[1:]).all(1) & ~ends[:-1]
    w = torch.tensor([0.3, -1.0, 2.0])
    seen = []

    def value_fn(x):
        seen.append(x.shape[0])
        return x @ w

    values, next_values = dataset_values(value_fn, obs, next_obs, following, terminals, chunk_size=256)
    assert sum(seen) == n + int((ends & ~terminals).sum())
    np.testing.assert_allclose(values, (obs @ w).numpy(), rtol=1e-6)
    want_next = (next_obs @ w).numpy()
    want_next[terminals.numpy()] = 0.0
    np.testing.assert_allclose(next_values, want_next, rtol=1e-5, atol=1e-6)
