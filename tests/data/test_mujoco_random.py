"""The MuJoCo random-policy generator reproduces gymnasium's own env.step exactly enough."""

from __future__ import annotations

import gymnasium
import mujoco
import numpy as np
import pytest

from opal_pipeline.data.mujoco_random import generate_locomotion_random

pytestmark = pytest.mark.mujoco


@pytest.mark.parametrize("task,env_id", [("halfcheetah", "HalfCheetah-v5"), ("hopper", "Hopper-v5")])
def test_generated_episodes_match_env_step(task, env_id):
    data = generate_locomotion_random(task, 1_200, seed=3)
    assert len(data) == 1_200
    env = gymnasium.make(env_id).unwrapped
    for episode in np.unique(data.episode_ids)[:3]:
        rows = np.flatnonzero(data.episode_ids == episode)
        env.np_random = np.random.default_rng([3, int(episode)])
        mujoco.mj_resetData(env.model, env.data)
        obs = env.reset_model()
        np.testing.assert_allclose(obs, data.observations[rows[0]], atol=1e-6)
        for row in rows:
            obs, reward, terminated, _, _ = env.step(data.actions[row])
            np.testing.assert_allclose(obs, data.next_observations[row], atol=1e-5)
            assert reward == pytest.approx(float(data.gt_rewards[row]), abs=1e-4)
            assert terminated == bool(data.terminals[row])
    env.close()


def test_hopper_falls_are_terminals_and_the_cut_is_a_timeout():
    data = generate_locomotion_random("hopper", 500, seed=0)
    ends = data.episode_ends()
    assert data.terminals[ends][:-1].all()  # random hoppers fall long before 1000 steps
    assert not (data.terminals & data.timeouts).any()
    assert data.terminals[-1] or data.timeouts[-1]
    assert not (data.terminals | data.timeouts)[~ends].any()


def test_cheetah_episodes_time_out_at_1000():
    data = generate_locomotion_random("halfcheetah", 2_500, seed=0)
    lengths = np.bincount(data.episode_ids)
    assert lengths.tolist() == [1000, 1000, 500]
    assert data.timeouts.sum() == 3 and not data.terminals.any()


def test_generation_does_not_depend_on_the_size():
    small = generate_locomotion_random("hopper", 300, seed=1)
    large = generate_locomotion_random("hopper", 600, seed=1)
    cut = np.flatnonzero(small.episode_ends())[-2] + 1  # the whole episodes of the small run
    np.testing.assert_array_equal(small.observations[:cut], large.observations[:cut])
