"""Tiny synthetic offline-RL problems shared by the rl tests (single-threaded torch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from opal_pipeline.data.schema import TransitionDataset


@pytest.fixture(autouse=True)
def _one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def expert_action(obs: np.ndarray) -> np.ndarray:
    """The action the tiny problem's reward favours: (B, 2) -> (B, 2) in [-0.6, 0.6]."""
    return (0.6 * np.stack([obs[:, 1], -obs[:, 0]], axis=1)).astype(np.float32)


def make_mixed_dataset(n: int = 2000, episode_len: int = 20, seed: int = 0):
    """(dataset, rewards): 2-d obs, 2-d actions; half the rows near-expert, half uniform.

    Reward -||a - expert(s)||^2 favours the expert rows; episodes of `episode_len` rows with
    next_observations[t] = observations[t+1] inside an episode, no terminals.
    """
    rng = np.random.default_rng(seed)
    obs_all = rng.uniform(-1, 1, size=(n + 1, 2)).astype(np.float32)
    obs, next_obs = obs_all[:-1].copy(), obs_all[1:].copy()
    episode_ids = np.arange(n) // episode_len
    ends = np.r_[episode_ids[1:] != episode_ids[:-1], True]
    next_obs[ends] = rng.uniform(-1, 1, size=(int(ends.sum()), 2)).astype(np.float32)
    expert = rng.random(n) < 0.5
    actions = np.where(
        expert[:, None],
        expert_action(obs) + 0.05 * rng.standard_normal((n, 2)),
        rng.uniform(-1, 1, size=(n, 2)),
    ).clip(-1, 1).astype(np.float32)
    rewards = -((actions - expert_action(obs)) ** 2).sum(axis=1).astype(np.float32)
    dataset = TransitionDataset(
        observations=obs,
        actions=actions,
        next_observations=next_obs,
        terminals=np.zeros(n, dtype=bool),
        timeouts=ends.copy(),
        episode_ids=episode_ids.astype(np.int64),
        segment_ids=episode_ids.astype(np.int64),
        gt_rewards=rewards.copy(),
    )
    return dataset, rewards


@pytest.fixture(scope="session")
def mixed_problem():
    """The default tiny problem (dataset, rewards, held-out observations (256, 2))."""
    dataset, rewards = make_mixed_dataset()
    held_out = np.random.default_rng(99).uniform(-1, 1, size=(256, 2)).astype(np.float32)
    return dataset, rewards, held_out


@pytest.fixture(scope="session")
def problem_factory():
    """make_mixed_dataset itself, for tests that need other sizes."""
    return make_mixed_dataset


@pytest.fixture(scope="session")
def expert():
    """expert_action itself: (B, 2) obs -> (B, 2) favoured actions."""
    return expert_action
