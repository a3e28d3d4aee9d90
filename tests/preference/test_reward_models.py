import numpy as np
import torch

from opal_pipeline.config.schema import RewardConfig
from opal_pipeline.data.snippets import build_query_pool, snippet_rows
from opal_pipeline.preference.active_learning import run_active_learning
from opal_pipeline.preference.dropout_model import DropoutRewardNet
from opal_pipeline.preference.labelers import OracleLabeler, Query, snippet_sums
from opal_pipeline.preference.reward_models import EnsembleRewardNet


def test_ensemble_returns_matrix_and_member_diversity():
    net = EnsembleRewardNet(3, (16, 8), members=4, seed=0)
    snippets = torch.randn(5, 7, 3)
    returns = net.predict_returns(snippets)
    assert returns.shape == (5, 4)
    assert not torch.allclose(returns[:, 0], returns[:, 1])  # different init seeds
    # the batched ensemble equals each member evaluated alone
    rewards = net.member_rewards(snippets.unsqueeze(0).expand(4, -1, -1, -1))
    torch.testing.assert_close(rewards.sum(-1).T, returns)


def test_ensemble_per_member_and_batched_paths_agree():
    """Training switches from one baddbmm per layer to one addmm per member at
    PER_MEMBER_MIN_ROWS rows; inference always runs per member. Same function, to rounding."""
    from opal_pipeline.preference.reward_models import PER_MEMBER_MIN_ROWS

    net = EnsembleRewardNet(4, (32, 16), members=3, seed=1)
    gen = torch.Generator().manual_seed(0)
    few = torch.randn(3, PER_MEMBER_MIN_ROWS - 1, 4, generator=gen)
    many = torch.cat([few, torch.randn(3, 1, 4, generator=gen)], 1)
    small, large = net.member_rewards(few.unsqueeze(2)), net.member_rewards(many.unsqueeze(2))
    torch.testing.assert_close(large[:, :-1], small, rtol=1e-5, atol=1e-6)
    shared = many[0]
    torch.testing.assert_close(net.predict_rewards(shared).T, net.member_rewards(
        shared.expand(3, -1, -1).unsqueeze(2)).squeeze(-1), rtol=1e-5, atol=1e-6)


def test_ensemble_is_reproducible():
    a = EnsembleRewardNet(3, (16,), members=2, seed=5).predict_returns(torch.ones(2, 3, 3))
    b = EnsembleRewardNet(3, (16,), members=2, seed=5).predict_returns(torch.ones(2, 3, 3))
    torch.testing.assert_close(a, b)


def test_dropout_passes_equal_full_masked_forward():
    net = DropoutRewardNet(3, (16, 16), dropout=0.5, passes=6, seed=0)
    states = torch.randn(10, 3, generator=torch.Generator().manual_seed(3))
    samples = net.predict_rewards(states, torch.Generator().manual_seed(1))
    assert samples.shape == (10, 6)
    assert samples.std(1).min() > 0  # passes differ
    # the mean over many passes approaches the deterministic (expected) reward
    many = DropoutRewardNet(3, (16, 16), dropout=0.5, passes=4000, seed=0)
    many.load_state_dict(net.state_dict())
    torch.testing.assert_close(many.predict_rewards(states).mean(1), net.mean_reward(states), atol=0.05, rtol=0.05)


def test_oracle_prefers_higher_return():
    gt = np.array([0, 0, 1, 1, 0, 0], dtype=np.float32)
    oracle = OracleLabeler(gt)
    out = oracle.label([Query(0, 0, 2, 2, 0), Query(1, 2, 0, 2, 0), Query(2, 0, 4, 2, 0)])
    assert out == [1.0, 0.0, 0.5]
    np.testing.assert_allclose(snippet_sums(gt, np.array([1, 2]), 2), [1.0, 2.0])


def _toy_problem(n=4000, length=5, seed=0):
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(n, 2)).astype(np.float32)
    gt = states[:, 0] - 0.5 * states[:, 1]  # a linear reward the net can learn
    pool = build_query_pool(np.zeros(n, dtype=np.int64), length, 300, 2000, 100, rng)
    return states, gt, pool


def _heldout_accuracy(model, states, gt, pool):
    pred = model.mean_reward(torch.from_numpy(states)).numpy()
    a = snippet_sums(pred, pool.heldout_left_starts, pool.length) < snippet_sums(pred, pool.heldout_right_starts, pool.length)
    b = snippet_sums(gt, pool.heldout_left_starts, pool.length) < snippet_sums(gt, pool.heldout_right_starts, pool.length)
    return float(np.mean(a == b))


def test_active_learning_learns_a_linear_reward():
    states, gt, pool = _toy_problem()
    snippets = torch.from_numpy(states)[snippet_rows(pool.snippet_starts, pool.length)]
    schedule = RewardConfig(hidden_sizes=[32, 16], ensemble_size=3, initial_pairs=20, initial_epochs=20,
                            rounds=5, queries_per_round=4, epochs_per_round=5, batch_size=8, learning_rate=3e-3)
    for acquisition in ("random", "disagreement", "infogain"):
        model = EnsembleRewardNet(2, (32, 16), 3, seed=0)
        result = run_active_learning(model, pool, snippets, OracleLabeler(gt), acquisition, schedule, seed=0)
        assert result.series["reward/labels"][-1][1] == 20 + 5 * 4
        assert len({(r.left_start, r.right_start) for r in result.labels}) == 40  # queried pairs leave the pool
        assert _heldout_accuracy(model, states, gt, pool) > 0.85, acquisition
    model = DropoutRewardNet(2, (32, 16), 0.2, 10, seed=0)
    run_active_learning(model, pool, snippets, OracleLabeler(gt), "disagreement", schedule, seed=0)
    assert _heldout_accuracy(model, states, gt, pool) > 0.85
