"""The policy stage's reward preparation and the group trainer's memory rules, on tiny data."""

from __future__ import annotations

import numpy as np
import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.config.yaml_source import ConfigError
from opal_pipeline.data.schema import TransitionDataset, write_parquet
from opal_pipeline.orchestration.dag import build_dag
from opal_pipeline.orchestration.groups import GroupPlanner, group_signature, unstackable_notices
from opal_pipeline.rl import stacked
from opal_pipeline.rl.replay import last_transitions
from opal_pipeline.stages import policy_group
from opal_pipeline.stages.policy import PolicyParams, normalize_rewards, training_data
from opal_pipeline.stages.policy_group import GroupMember, group_size_that_fits, train_group


def tiny_dataset(n: int = 200, terminal_every: int = 0) -> TransitionDataset:
    rng = np.random.default_rng(0)
    episodes = np.arange(n) // 20
    terminals = np.zeros(n, dtype=bool)
    if terminal_every:
        terminals[terminal_every - 1::terminal_every] = True
    return TransitionDataset(
        observations=rng.standard_normal((n, 3)).astype(np.float32),
        actions=rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        next_observations=rng.standard_normal((n, 3)).astype(np.float32),
        terminals=terminals, timeouts=np.zeros(n, dtype=bool), episode_ids=episodes.astype(np.int64),
        segment_ids=episodes.astype(np.int64), gt_rewards=np.arange(n, dtype=np.float32) / n + 1.0)


def params(**overrides):
    p = {"algorithm": "bc", "algorithm_params": {}, "updates": 6, "batch_size": 16,
         "normalize_reward": "auto", "replay_buffer": None, "log_every": 3, "reward_source": "gt", "seed": 0}
    return PolicyParams(**{**p, **overrides})


def test_normalize_rewards_modes():
    r = np.array([1.0, 2.0, 3.0, 6.0], dtype=np.float32)
    none = np.zeros(4, dtype=bool)
    some = np.array([False, False, False, True])
    z = (r - r.mean()) / r.std()
    np.testing.assert_allclose(normalize_rewards(r, True, some), z, rtol=1e-6)
    np.testing.assert_allclose(normalize_rewards(r, "auto", none), z, rtol=1e-6)
    scaled = normalize_rewards(r, "auto", some)  # terminals: no shift, so every reward stays positive
    np.testing.assert_allclose(scaled, r / r.std(), rtol=1e-6)
    assert (scaled > 0).all() and (z < 0).any()
    assert normalize_rewards(r, False, some) is r
    constant = np.full(4, 0.5, dtype=np.float32)
    assert normalize_rewards(constant, "auto", some) is constant
    assert normalize_rewards(constant, "nonnegative", some) is constant


def test_nonnegative_anchors_a_learned_rewards_offset_at_its_smallest_step():
    """Two rewards that differ by a constant (all Bradley-Terry can tell apart) train on the
    same rewards under "nonnegative", the smallest at 0 and the spread as the z-score's."""
    shape = np.array([-0.5, 0.0, 0.25, 1.5], dtype=np.float32)
    some = np.array([False, False, False, True])
    low, high = (normalize_rewards(shape + c, "nonnegative", some) for c in (-3.0, 7.0))
    np.testing.assert_allclose(low, high, atol=1e-6)
    np.testing.assert_allclose(low, (shape - shape.min()) / shape.std(), rtol=1e-6)
    assert low.min() == 0.0 and low.dtype == np.float32


def test_replay_buffer_keeps_the_last_transitions_in_order_with_their_rewards():
    data = tiny_dataset()
    view = last_transitions(data, 50)
    assert len(view) == 50 and np.shares_memory(view.observations, data.observations)
    np.testing.assert_array_equal(view.observations, data.observations[-50:])
    assert last_transitions(data, 10_000) is data
    trained, rewards = training_data(params(replay_buffer=50, normalize_reward=False), data, None)
    np.testing.assert_array_equal(rewards, data.gt_rewards[-50:])
    np.testing.assert_array_equal(trained.actions, data.actions[-50:])


def test_rl_settings_are_checked(tiny_workflow):
    for bad in ("rl.normalize_reward=maybe", "rl.normalize_reward=1", "rl.device=gpu", "rl.replay_buffer=0",
                "rl.batched_policies=sometimes"):
        with pytest.raises(ConfigError, match=bad.split("=")[0].split(".")[1]):
            load_sweep(tiny_workflow, [bad])
    load_sweep(tiny_workflow, ["rl.normalize_reward=nonnegative"])  # the offset anchor is a mode too


def test_group_size_that_fits():
    assert group_size_that_fits(lambda k: 100 * k, 15, 10_000) == 15
    assert group_size_that_fits(lambda k: 100 * k, 15, 750) == 7
    assert group_size_that_fits(lambda k: 100 * k, 15, 10) == 1  # never 0: one is tried, and may fail alone


def group_members(tmp_path, n_members: int, data: TransitionDataset):
    path = tmp_path / "dataset.parquet"
    write_parquet(data, path)
    sources = ["gt", "zero", "avg"]
    members = [GroupMember(f"k{i}", f"cell{i}", params(reward_source=sources[i % 3], seed=i), 100 + i)
               for i in range(n_members)]
    return path, members


def run_group(path, members):
    published, failed, log = {}, {}, []
    train_group(members, path, lambda m, data, result, share, size: published.__setitem__(m.key, (result, size)),
                lambda m, err: failed.__setitem__(m.key, err), log=log.append)
    return published, failed, log


def test_group_matches_one_at_a_time_and_splits_when_memory_is_short(tmp_path, monkeypatch):
    data = tiny_dataset()
    path, members = group_members(tmp_path, 5, data)
    whole, failed, log = run_group(path, members)
    assert not failed and not log and {size for _, size in whole.values()} == {5}

    per_policy = stacked.estimate_group_bytes("bc", {}, 3, 2, 2, len(data), 16) - \
        stacked.estimate_group_bytes("bc", {}, 3, 2, 1, len(data), 16)
    need_two = stacked.estimate_group_bytes("bc", {}, 3, 2, 2, len(data), 16)
    monkeypatch.setattr(policy_group, "available_memory_bytes",
                        lambda: int((need_two + per_policy // 2) / policy_group.MEMORY_HEADROOM))
    split, failed, log = run_group(path, members)
    assert not failed and len(log) == 1 and "split into 3 groups of up to 2" in log[0]
    assert sorted(size for _, size in split.values()) == [1, 2, 2, 2, 2]
    for key, (result, _) in whole.items():  # the same policies, however grouped (up to float rounding:
        for name, tensor in result.state.items():  # a batched GEMM's sums depend on the batch count)
            np.testing.assert_allclose(tensor.numpy(), split[key][0].state[name].numpy(), rtol=1e-4, atol=1e-6)


def test_out_of_memory_halves_the_group_and_a_single_policy_fails_alone(tmp_path, monkeypatch):
    path, members = group_members(tmp_path, 4, tiny_dataset())
    real = policy_group.train_stacked
    sizes = []

    def fragile(algorithm, params, data, rewards, seeds, **kwargs):
        sizes.append(len(seeds))
        if len(seeds) > 1 or seeds[0] == 103:
            raise RuntimeError("[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: can't allocate memory")
        return real(algorithm, params, data, rewards, seeds, **kwargs)

    monkeypatch.setattr(policy_group, "train_stacked", fragile)
    published, failed, log = run_group(path, members)
    assert sizes == [4, 2, 1, 1, 2, 1, 1]
    assert sorted(published) == ["k0", "k1", "k2"] and list(failed) == ["k3"]
    assert [line.split(" ran out")[0] for line in log] == ["policy group of 4 (bc, cell0)",
                                                          "policy group of 2 (bc, cell0)",
                                                          "policy group of 2 (bc, cell2)"]

    def broken(*args, **kwargs):
        raise RuntimeError("shape mismatch")  # not memory: no retry, the error goes up

    monkeypatch.setattr(policy_group, "train_stacked", broken)
    with pytest.raises(RuntimeError, match="shape mismatch"):
        run_group(path, members)


def test_planner_groups_a_tasks_policies_and_notices_unstackable(tiny_workflow):
    dag = build_dag(load_sweep(tiny_workflow, ["algorithms=[awr, bcq]"]))
    policies = [n for n in dag.nodes.values() if n.stage == "policy"]
    signatures = {n.params.algorithm: set() for n in policies}
    for node in policies:
        signatures[node.params.algorithm].add(group_signature(node))
    assert len(signatures["awr"]) == 1 and None not in signatures["awr"] and signatures["bcq"] == {None}
    assert unstackable_notices(dag) == ["rl.batched_policies: 'bcq' cannot be stacked (stackable: awr, bc, iql); "
                                        "its policies train one at a time"]
    planner = GroupPlanner(dag)
    awr = [n for n in policies if n.params.algorithm == "awr"]
    assert all(planner.hold(n) for n in awr[:-1]) and not list(planner.release({n.key for n in awr[:-1]}))
    assert planner.hold(awr[-1]) and list(planner.release({n.key for n in awr})) == [awr]

    alone = build_dag(load_sweep(tiny_workflow, ["rl.batched_policies=false"]))
    assert all(group_signature(n) is None for n in alone.nodes.values()) and not unstackable_notices(alone)
    keys = sorted(n.key for n in alone.nodes.values() if n.stage == "policy")
    assert keys == sorted(n.key for n in awr)  # batching is not part of any key


def test_split_group_obeys_group_size_only():
    from types import SimpleNamespace

    from opal_pipeline.orchestration.groups import split_group

    def nodes(n, size=None):
        return [SimpleNamespace(key=str(i), options={"group_size": size}) for i in range(n)]

    sizes = lambda parts: [len(p) for p in parts]  # noqa: E731
    assert sizes(split_group(nodes(21))) == [21]  # unset: one group, on any machine
    assert sizes(split_group(nodes(21, size=11))) == [11, 10]
    assert sizes(split_group(nodes(21, size=8))) == [7, 7, 7]
    assert sizes(split_group(nodes(21, size=40))) == [21]
    assert sizes(split_group(nodes(3, size=1))) == [1, 1, 1]
    assert [n.key for p in split_group(nodes(5, size=2)) for n in p] == list("01234")  # DAG order kept
