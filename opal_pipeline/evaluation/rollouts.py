"""Score a policy by rollouts in the real environment (the only place the env is touched)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium
import numpy as np

Policy = Callable[[np.ndarray], np.ndarray]  # observations (B, D) -> actions (B, A)


@dataclass(frozen=True)
class RolloutResult:
    """returns, lengths: (E,) per episode; the env's (ground-truth) reward summed."""

    returns: np.ndarray
    lengths: np.ndarray


def rollout_returns(make_env: Callable[[int | None], gymnasium.Env], policy: Policy, episodes: int, seed: int,
                    max_steps: int) -> RolloutResult:
    """Run `episodes` episodes in lockstep (one env each, one batched policy call per step).

    Episode e resets with seed `seed + e`, so every policy meets the same start states.
    """
    envs = [make_env(None) for _ in range(episodes)]
    try:
        obs = np.stack([env.reset(seed=seed + e)[0] for e, env in enumerate(envs)]).astype(np.float32)
        returns = np.zeros(episodes)
        lengths = np.zeros(episodes, dtype=np.int64)
        alive = np.ones(episodes, dtype=bool)
        for _ in range(max_steps):
            index = np.flatnonzero(alive)
            if len(index) == 0:
                break
            actions = policy(obs[index])
            for row, e in enumerate(index):
                next_obs, reward, terminated, truncated, _ = envs[e].step(actions[row])
                returns[e] += reward
                lengths[e] += 1
                obs[e] = next_obs
                if terminated or truncated:
                    alive[e] = False
        return RolloutResult(returns, lengths)
    finally:
        for env in envs:
            env.close()


class ScoredEnv(gymnasium.Wrapper):
    """An env whose reward is a supervisor's score(observations (1, D), actions (1, A), next_observations (1, D))."""

    def __init__(self, env: gymnasium.Env, score: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]):
        super().__init__(env)
        self.score = score
        self._obs: np.ndarray | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = np.asarray(obs, dtype=np.float32)
        return obs, info

    def step(self, action):
        obs, _, terminated, truncated, info = self.env.step(action)
        prev, self._obs = self._obs, np.asarray(obs, dtype=np.float32)
        reward = float(self.score(prev[None], np.asarray(action, dtype=np.float32)[None], self._obs[None])[0])
        return obs, reward, terminated, truncated, info


def random_policy(action_space: gymnasium.spaces.Box, seed: int) -> Policy:
    """A uniform random policy over a Box action space (the 0 of normalized scores)."""
    rng = np.random.default_rng(seed)
    low, high = action_space.low, action_space.high

    def act(observations: np.ndarray) -> np.ndarray:
        return rng.uniform(low, high, size=(len(observations), *low.shape)).astype(np.float32)

    return act


def normalized_score(raw: float, random_return: float, reference_return: float) -> float:
    """100 * (raw - random) / (reference - random): the reference (offline RL on the ground
    truth reward) is 100 and the random policy 0, as in the paper's Table 2."""
    span = reference_return - random_return
    if abs(span) < 1e-12:
        return float("nan")
    return 100.0 * (raw - random_return) / span
