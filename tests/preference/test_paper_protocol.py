"""The authors' reward-learning settings (protocol: paper), each on a tiny hand-made case."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from opal_pipeline.config.schema import RewardConfig
from opal_pipeline.data.snippets import build_query_pool, snippet_rows
from opal_pipeline.preference import active_learning
from opal_pipeline.preference.acquisition import information_gain
from opal_pipeline.preference.active_learning import run_active_learning
from opal_pipeline.preference.dropout_model import DropoutRewardNet
from opal_pipeline.preference.labelers import OracleLabeler
from opal_pipeline.preference.reward_models import make_reward_model
from opal_pipeline.preference.training import PreferenceTrainer
from opal_pipeline.store.keys import derive_seed


def _authors_pref_info_gain(rewards_x, rewards_y, beta):
    """reward_learning/utils.py `pref_info_gain` and `stable_softmax`, verbatim maths."""
    x = beta * np.stack((rewards_x, rewards_y), axis=1)
    z = x - np.max(x, axis=-1, keepdims=True)
    probs = np.exp(z) / np.sum(np.exp(z), axis=-1, keepdims=True)
    hs = -np.sum(probs * np.log2(probs), axis=1)
    ave = np.mean(probs, axis=0)
    return -np.sum(ave * np.log2(ave)) - np.mean(hs)


def test_information_gain_in_bits_with_beta_10_hand_computed():
    # Two posterior samples: R(right) - R(left) = +0.1 and -0.1, so beta * diff = +1 and -1.
    left = np.array([[0.0, 0.0]])
    right = np.array([[0.1, -0.1]])
    p = 1.0 / (1.0 + math.exp(-1.0))  # 0.7310585786
    h_bits = -(p * math.log2(p) + (1 - p) * math.log2(1 - p))  # 0.8399... bits
    expected = 1.0 - h_bits  # mean p = 0.5 -> 1 bit
    assert expected == pytest.approx(0.16005, abs=1e-5)
    got = information_gain(left, right, beta=10.0, base=2.0)
    assert got[0] == pytest.approx(expected, abs=1e-12)
    # The authors' code gives the same number (their softmax over (left, right) returns) ...
    assert got[0] == pytest.approx(_authors_pref_info_gain([0.0, 0.0], [0.1, -0.1], 10), abs=1e-12)
    # ... and nats differ from bits by ln 2.
    assert information_gain(left, right, beta=10.0)[0] == pytest.approx(expected * math.log(2), abs=1e-12)


def _tiny_case(n=600, length=5):
    rng = np.random.default_rng(0)
    states = torch.from_numpy(rng.standard_normal((n, 3)).astype(np.float32))
    pool = build_query_pool(np.zeros(n, dtype=np.int64), length, 30, 80, 5, np.random.default_rng(1))
    return states, pool, states[snippet_rows(pool.snippet_starts, length)], states[:, 0].numpy().astype(np.float64)


def test_dropout_mask_is_shared_by_every_state_of_both_snippets_of_a_pair():
    states, pool, snippets, _ = _tiny_case()
    net = DropoutRewardNet(3, (8, 6), 0.5, 7, seed=3, mask_mode="per_pair")
    left, right = torch.tensor([0, 0, 9]), torch.tensor([0, 2, 9])
    got_left, got_right = net.predict_pair_returns(snippets, left, right, torch.Generator().manual_seed(5))
    # Replay the masks: pass k of pair i multiplies every state of both snippets by mask[i, k].
    masks = net._keep_masks(3, 6, torch.Generator().manual_seed(5)).float()  # (P, passes, H)
    with torch.no_grad():
        for i, (a, b) in enumerate(zip(left.tolist(), right.tolist())):
            for k in range(7):
                head = lambda s: (net._features(s) * masks[i, k] / 0.5 @ net.head.weight.T).squeeze(-1) + net.head.bias
                assert got_left[i, k] == pytest.approx(float(head(snippets[a]).sum()), rel=1e-5, abs=1e-5)
                assert got_right[i, k] == pytest.approx(float(head(snippets[b]).sum()), rel=1e-5, abs=1e-5)
    assert torch.equal(got_left[0], got_right[0])  # a snippet paired with itself: same mask, same return
    assert got_left[0].std() > 0  # but the passes differ
    assert not torch.equal(got_left[0], got_left[1])  # and each pair draws its own masks (as the authors)


def test_relu_head_pair_returns_replay_the_authors_masked_forward():
    states, pool, snippets, _ = _tiny_case()
    net = DropoutRewardNet(3, (8, 6), 0.5, 7, seed=3, mask_mode="per_pair", output="relu")
    with torch.no_grad():
        net.head.bias.fill_(-0.05)  # some states below zero before the relu, some above
    left, right = torch.arange(0, 12), torch.arange(12, 24)
    got_left, got_right = net._relu_pair_returns(  # chunks of 5 pairs: the chunk seams are covered
        torch.stack([net._features(s) for s in snippets]), left, right,
        net._keep_masks(12, 6, torch.Generator().manual_seed(5)).float(), pairs_per_chunk=5)
    assert torch.equal(torch.stack(net.predict_pair_returns(snippets, left, right, torch.Generator().manual_seed(5))),
                       torch.stack((got_left, got_right)))
    masks = net._keep_masks(12, 6, torch.Generator().manual_seed(5)).float()
    clipped = 0
    with torch.no_grad():
        for i, (a, b) in enumerate(zip(left.tolist(), right.tolist())):
            for k in range(7):
                pre = lambda s: (net._features(s) * masks[i, k] / 0.5 @ net.head.weight.T).squeeze(-1) + net.head.bias
                clipped += int((pre(snippets[a]) < 0).sum())
                assert got_left[i, k] == pytest.approx(float(torch.relu(pre(snippets[a])).sum()), rel=1e-5, abs=1e-6)
                assert got_right[i, k] == pytest.approx(float(torch.relu(pre(snippets[b])).sum()), rel=1e-5, abs=1e-6)
    assert clipped > 0  # the relu did clip: a linear sum would differ


def test_relu_head_rewards_are_never_negative_and_linear_ones_can_be():
    states = torch.randn(200, 3, generator=torch.Generator().manual_seed(0))
    relu = DropoutRewardNet(3, (8, 6), 0.5, 5, seed=1, output="relu")
    linear = DropoutRewardNet(3, (8, 6), 0.5, 5, seed=1)
    for net in (relu, linear):
        with torch.no_grad():
            net.head.bias.fill_(-0.05)
    assert linear.mean_reward(states).min() < 0 and linear.predict_rewards(states).min() < 0
    assert relu.mean_reward(states).min() == 0 and relu.predict_rewards(states).min() == 0
    assert relu.member_rewards(states.reshape(1, 20, 10, 3)).min() == 0
    torch.testing.assert_close(relu.mean_reward(states), linear.mean_reward(states).clamp_min(0))
    with pytest.raises(ValueError, match="unknown dropout output 'tanh'"):
        DropoutRewardNet(3, (8,), 0.5, 5, seed=1, output="tanh")


def test_training_masks_are_shared_by_both_snippets_of_a_pair():
    net = DropoutRewardNet(3, (8, 6), 0.5, 4, seed=0, mask_mode="per_pair")
    one_state = torch.randn(3)
    states = one_state.expand(1, 6, 4, 3)  # 3 pairs x (left, right), 4 identical states each
    rewards = net.member_rewards(states).detach()  # (1, 6, 4)
    pairs = rewards.reshape(3, 2, 4)
    assert torch.equal(pairs[:, 0], pairs[:, 1])  # left and right of each pair: one mask
    assert torch.equal(pairs[..., :1].expand_as(pairs), pairs)  # every state of the pair: one mask
    assert len(set(pairs[:, 0, 0].tolist())) > 1  # pairs draw different masks


def test_dropout_net_leaves_the_global_torch_generator_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    a = DropoutRewardNet(3, (8, 6), 0.5, 4, seed=7)
    assert torch.equal(torch.rand(3), expected)
    b = DropoutRewardNet(3, (8, 6), 0.5, 4, seed=7)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    c = DropoutRewardNet(3, (8, 6), 0.5, 4, seed=8)
    assert not torch.equal(a.head.weight, c.head.weight)


def test_reset_optimizer_starts_a_new_adam():
    _, _, snippets, _ = _tiny_case()
    model = make_reward_model("ensemble", 3, (8,), 2, 0.5, 4, 0, torch.zeros(3), torch.ones(3))
    trainer = PreferenceTrainer(model, snippets, 1e-3, 0.0, 1, seed=0)
    trainer.epoch(np.array([0, 1]), np.array([2, 3]), np.array([1.0, 0.0], dtype=np.float32))
    old = trainer.optimizer
    assert old.state  # Adam has moments now
    trainer.reset_optimizer()
    assert trainer.optimizer is not old and not trainer.optimizer.state
    assert trainer.optimizer.param_groups[0]["lr"] == 1e-3


@pytest.mark.parametrize("fresh", [False, True])
def test_a_new_optimiser_each_round_when_asked(monkeypatch, fresh):
    states, pool, snippets, gt = _tiny_case()
    made = []
    original = PreferenceTrainer._new_optimizer

    def spy(self):
        made.append(1)
        return original(self)

    monkeypatch.setattr(PreferenceTrainer, "_new_optimizer", spy)
    model = make_reward_model("ensemble", 3, (8,), 2, 0.5, 4, 0, torch.zeros(3), torch.ones(3))
    schedule = RewardConfig(hidden_sizes=[8], ensemble_size=2, rounds=3, initial_pairs=2, fresh_optimizer=fresh)
    run_active_learning(model, pool, snippets, OracleLabeler(gt), "random", schedule, seed=0)
    assert len(made) == (1 + 3 if fresh else 1)


def test_each_member_draws_its_own_initial_pairs(monkeypatch):
    states, pool, snippets, gt = _tiny_case()
    seen = []
    original = PreferenceTrainer.epoch

    def spy(self, sets, *rest):
        seen.append([tuple(zip(s[0].tolist(), s[1].tolist())) for s in sets])
        return original(self, sets, *rest)

    monkeypatch.setattr(PreferenceTrainer, "epoch", spy)
    model = make_reward_model("ensemble", 3, (8,), 3, 0.5, 4, 0, torch.zeros(3), torch.ones(3))
    schedule = RewardConfig(hidden_sizes=[8], ensemble_size=3, rounds=1, initial_pairs=4, initial_epochs=1,
                            member_initial_pairs=True)
    result = run_active_learning(model, pool, snippets, OracleLabeler(gt), "disagreement", schedule, seed=11)
    first = seen[0]
    assert len(first) == 3 and all(len(s) == 4 for s in first)
    assert len(set(first)) == 3  # three different sets
    for m, pairs in enumerate(first):  # seeded by (seed, member index)
        ids = np.random.default_rng(derive_seed(11, "reward/initial_pairs", m)).choice(len(pool.left), 4, replace=False)
        assert pairs == tuple(zip(pool.left[ids].tolist(), pool.right[ids].tolist()))
    asked = [r.pair_id for r in result.labels if r.round == 0]
    assert len(asked) == len(set(asked))  # a pair drawn by two members is asked once
    queried = set(zip(*[[pool.left[r.pair_id], pool.right[r.pair_id]] for r in result.labels if r.round == 1]))
    assert all(len(s) == 5 for s in seen[1])  # the round's query joins every member's set
    shared = set(seen[1][0]) & set(seen[1][1]) & set(seen[1][2])
    assert {(int(a), int(b)) for a, b in zip(*queried)} <= shared


def test_shared_initial_pairs_by_default(monkeypatch):
    states, pool, snippets, gt = _tiny_case()
    seen = []
    original = PreferenceTrainer.epoch
    monkeypatch.setattr(PreferenceTrainer, "epoch",
                        lambda self, sets, *r: seen.append([s[0].tolist() for s in sets]) or original(self, sets, *r))
    model = make_reward_model("ensemble", 3, (8,), 3, 0.5, 4, 0, torch.zeros(3), torch.ones(3))
    run_active_learning(model, pool, snippets, OracleLabeler(gt), "random",
                        RewardConfig(hidden_sizes=[8], ensemble_size=3, rounds=0, initial_epochs=1), seed=0)
    assert seen[0][0] == seen[0][1] == seen[0][2]


@pytest.mark.parametrize("remove", [True, False])
def test_queried_pairs_stay_in_the_pool_when_asked(remove):
    n, length = 40, 5
    states = torch.from_numpy(np.random.default_rng(0).standard_normal((n, 3)).astype(np.float32))
    pool = build_query_pool(np.zeros(n, dtype=np.int64), length, 2, 10, 0, np.random.default_rng(0))
    assert len(pool.left) == 1  # two snippets: a single candidate pair
    snippets = states[snippet_rows(pool.snippet_starts, length)]
    model = make_reward_model("ensemble", 3, (8,), 2, 0.5, 4, 0, torch.zeros(3), torch.ones(3))
    schedule = RewardConfig(hidden_sizes=[8], ensemble_size=2, rounds=2, initial_pairs=1, remove_queried=remove)
    result = run_active_learning(model, pool, snippets, OracleLabeler(states[:, 0].numpy()), "disagreement",
                                 schedule, seed=0)
    assert [r.round for r in result.labels] == ([0] if remove else [0, 1, 2])


def test_pool_from_the_first_ten_percent_consecutive():
    n, length = 1_000_000, 50
    episodes = np.zeros(n, dtype=np.int64)
    pool = build_query_pool(episodes, length, 2000, 10000, 500, np.random.default_rng(0),
                            fraction=0.1, layout="consecutive")
    # The authors' pool: N / 50 // 10 = 2,000 back-to-back snippets from row 0, 5 pairs per snippet.
    assert np.array_equal(pool.snippet_starts, np.arange(0, 100_000, 50))
    assert len(pool.left) == 10_000 and np.all(pool.left != pool.right)
    held = np.concatenate([pool.heldout_left_starts, pool.heldout_right_starts])
    assert len(pool.heldout_left_starts) == 500 and held.min() >= 100_000  # held out from the other 90%


def test_pool_fraction_random_layout_and_episode_boundaries():
    episodes = np.repeat(np.arange(10), 100)  # 10 episodes of 100 rows
    pool = build_query_pool(episodes, 30, 50, 40, 5, np.random.default_rng(0), fraction=0.2)
    assert pool.snippet_starts.max() + 30 <= 200
    rows = snippet_rows(pool.snippet_starts, 30)
    assert np.all(episodes[rows] == episodes[rows[:, :1]])
    consecutive = build_query_pool(episodes, 30, 50, 40, 5, np.random.default_rng(0), fraction=0.2,
                                   layout="consecutive")
    assert consecutive.snippet_starts.tolist() == [0, 30, 60, 120, 150]  # 90..119 crosses an episode end


def test_paper_schedule_runs_with_dropout_per_pair():
    states, pool, snippets, gt = _tiny_case()
    schedule = RewardConfig(hidden_sizes=[8, 6], rounds=2, initial_pairs=3, dropout_passes=5, dropout_mask="per_pair",
                            learning_rate=5e-5, fresh_optimizer=True, member_initial_pairs=True,
                            remove_queried=False, rationality=10.0, entropy_base=2.0)
    model = make_reward_model("dropout", 3, (8, 6), 1, 0.5, 5, 0, states.mean(0), states.std(0), "per_pair")
    result = run_active_learning(model, pool, snippets, OracleLabeler(gt), "infogain", schedule, seed=0)
    assert [r.round for r in result.labels] == [0, 0, 0, 1, 2]
    assert result.series["reward/labels"][-1] == (2, 5.0)


def test_module_has_no_global_seeding():
    import inspect

    from opal_pipeline.preference import dropout_model

    for module in (dropout_model, active_learning):
        assert "manual_seed(seed)" not in inspect.getsource(module).replace("Generator().manual_seed", "")


def test_heldout_snippets_never_overlap_the_pool():
    episodes = np.zeros(3000, dtype=np.int64)
    pool = build_query_pool(episodes, 25, 40, 100, 30, np.random.default_rng(3), layout="consecutive")
    assert pool.snippet_starts.tolist() == list(range(0, 1000, 25))  # 40 back-to-back snippets
    held = np.concatenate([pool.heldout_left_starts, pool.heldout_right_starts])
    assert len(held) == 60 and len(set(held.tolist())) == 60
    covered = set(snippet_rows(pool.snippet_starts, 25).ravel().tolist())
    assert not covered & set(snippet_rows(held, 25).ravel().tolist())
