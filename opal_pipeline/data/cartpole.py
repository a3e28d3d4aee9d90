"""Open-ended CartPole (paper section 5.3.3): continuous force, no termination, 200-step runs.

Dynamics: the classic cart-pole equations with gymnasium's ``CartPole-v1`` constants and its
explicit Euler integrator (g = 9.8, cart 1.0 kg, pole 0.1 kg, half-length 0.5 m, tau = 0.02 s),
written in numpy and batched over runs.  The action is a continuous force in [-1, 1] scaled to
+-FORCE_MAG = 10 N.  Nothing terminates: the pole may swing below the track and the cart may
leave the visible track; every run lasts EPISODE_STEPS = 200 steps.

State (x, x_dot, theta, theta_dot) with theta = 0 upright and theta > 0 leaning toward +x, so
theta_dot > 0 is a *clockwise* rotation seen with x to the right and up at the top (gymnasium's
drawing).  Observation (5,) float32: (x, x_dot, cos theta, sin theta, theta_dot), so the angle
wraps.

Supervisor scores (per transition, on next_observations (N, 5) -> (N,) float32):

* ``balance``:  ``(1 + cos theta) / 2 * centred(x)``: 1 upright at the centre.
* ``windmill-cw`` / ``windmill-ccw``: ``s * theta_dot * centred(x)`` with s = +1 / -1:
  spinning the pole fast in the asked direction while the cart stays near the centre.

``centred(x) = exp(-(x / 2.4)^2)`` (2.4 m is gymnasium's track half-width).
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium
import numpy as np

from opal_pipeline.data.schema import TransitionDataset

GRAVITY = 9.8
MASS_CART = 1.0
MASS_POLE = 0.1
TOTAL_MASS = MASS_CART + MASS_POLE
HALF_LENGTH = 0.5
POLE_MASS_LENGTH = MASS_POLE * HALF_LENGTH
FORCE_MAG = 10.0
TAU = 0.02
EPISODE_STEPS = 200
RESET_RANGE = 0.05
"""Each state variable starts uniform in [-0.05, 0.05] (gymnasium's CartPole reset)."""
TRACK_HALF_WIDTH = 2.4


def cartpole_step(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """One Euler step. state (N, 4) float64 (x, x_dot, theta, theta_dot); action (N,) in
    [-1, 1] (clipped), force = FORCE_MAG * action. Returns the new state (N, 4) float64."""
    x, x_dot, theta, theta_dot = state.T
    force = FORCE_MAG * np.clip(action, -1.0, 1.0)
    cos, sin = np.cos(theta), np.sin(theta)
    temp = (force + POLE_MASS_LENGTH * theta_dot**2 * sin) / TOTAL_MASS
    theta_acc = (GRAVITY * sin - cos * temp) / (
        HALF_LENGTH * (4.0 / 3.0 - MASS_POLE * cos**2 / TOTAL_MASS)
    )
    x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS
    return np.stack(
        [x + TAU * x_dot, x_dot + TAU * x_acc, theta + TAU * theta_dot, theta_dot + TAU * theta_acc],
        axis=1,
    )


def observe(state: np.ndarray) -> np.ndarray:
    """(N, 5) float32 (x, x_dot, cos theta, sin theta, theta_dot) of states (N, 4)."""
    x, x_dot, theta, theta_dot = state.T
    return np.stack([x, x_dot, np.cos(theta), np.sin(theta), theta_dot], axis=1).astype(np.float32)


def centred(x: np.ndarray) -> np.ndarray:
    """(N,) float64 exp(-(x / 2.4)^2)."""
    return np.exp(-((np.asarray(x, dtype=np.float64) / TRACK_HALF_WIDTH) ** 2))


def balance_score(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
    """(N,) float32 (1 + cos theta) / 2 * centred(x) of next_observations (N, 5)."""
    s = np.asarray(next_observations, dtype=np.float64)
    return ((1.0 + s[:, 2]) / 2.0 * centred(s[:, 0])).astype(np.float32)


def windmill_score(direction: float) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """score(obs, act, next_obs) -> (N,) float32 ``direction * theta_dot * centred(x)``;
    direction +1 = clockwise (theta_dot > 0), -1 = counter-clockwise."""

    def score(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
        s = np.asarray(next_observations, dtype=np.float64)
        return (direction * s[:, 4] * centred(s[:, 0])).astype(np.float32)

    return score


CARTPOLE_SCORES = {
    "balance": balance_score,
    "windmill-cw": windmill_score(+1.0),
    "windmill-ccw": windmill_score(-1.0),
}


def generate_cartpole(
    steps: int,
    seed: int,
    score: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    episode_steps: int = EPISODE_STEPS,
) -> TransitionDataset:
    """round(steps / 200) (at least 1) runs of 200 steps under a uniform random force.

    Each run starts as gymnasium's CartPole reset; actions uniform in [-1, 1] (float32);
    ``timeouts`` True on the last row of every run, ``terminals`` all False, ``episode_ids`` =
    ``segment_ids`` = run index, ``gt_rewards = score(...)``.  Rows are run-major (run 0's 200
    rows, then run 1's ...).  Arrays: observations (N, 5), actions (N, 1), N = runs * 200.
    """
    if steps <= 0:
        raise ValueError(f"steps is {steps}; expected a positive number of transitions")
    runs = max(1, int(round(steps / episode_steps)))
    rng = np.random.default_rng(seed)
    state = rng.uniform(-RESET_RANGE, RESET_RANGE, size=(runs, 4))
    actions = rng.uniform(-1.0, 1.0, size=(episode_steps, runs)).astype(np.float32)
    states = np.empty((episode_steps + 1, runs, 4))
    states[0] = state
    for t in range(episode_steps):
        states[t + 1] = cartpole_step(states[t], actions[t].astype(np.float64))
    obs = observe(states.reshape(-1, 4)).reshape(episode_steps + 1, runs, 5)
    observations = obs[:-1].transpose(1, 0, 2).reshape(-1, 5)
    next_observations = obs[1:].transpose(1, 0, 2).reshape(-1, 5)
    flat_actions = actions.T.reshape(-1, 1)
    n = runs * episode_steps
    timeouts = np.zeros(n, dtype=bool)
    timeouts[episode_steps - 1 :: episode_steps] = True
    ids = np.repeat(np.arange(runs, dtype=np.int64), episode_steps)
    return TransitionDataset(
        observations=np.ascontiguousarray(observations),
        actions=np.ascontiguousarray(flat_actions),
        next_observations=np.ascontiguousarray(next_observations),
        terminals=np.zeros(n, dtype=bool),
        timeouts=timeouts,
        episode_ids=ids,
        segment_ids=ids.copy(),
        gt_rewards=score(observations, flat_actions, next_observations).astype(np.float32),
    )


class OpenCartPoleEnv(gymnasium.Env):
    """The open-ended CartPole as a gymnasium env; reward = the supervisor's score.

    observation: (5,) float32 (x, x_dot, cos theta, sin theta, theta_dot); action: (1,)
    float32 in [-1, 1]; never terminates, truncates after `episode_steps` (200) steps.
    """

    metadata = {"render_modes": []}

    def __init__(self, score: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                 episode_steps: int = EPISODE_STEPS) -> None:
        self._score = score
        self.max_episode_steps = int(episode_steps)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._state = np.zeros((1, 4))
        self._t = 0

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a run at uniform [-0.05, 0.05]^4; returns (obs (5,), {})."""
        super().reset(seed=seed)
        self._state = self.np_random.uniform(-RESET_RANGE, RESET_RANGE, size=(1, 4))
        self._t = 0
        return observe(self._state)[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply force FORCE_MAG * clip(action, -1, 1) for one 0.02 s step."""
        act = np.clip(np.asarray(action, dtype=np.float32).reshape(1), -1.0, 1.0)
        before = observe(self._state)
        self._state = cartpole_step(self._state, act.astype(np.float64))
        self._t += 1
        obs = observe(self._state)
        reward = float(self._score(before, act[None], obs)[0])
        return obs[0], reward, False, self._t >= self.max_episode_steps, {"theta": float(self._state[0, 2])}


def make_cartpole_env(score: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
                      seed: int | None = None) -> OpenCartPoleEnv:
    """An OpenCartPoleEnv; with `seed` its generators are seeded."""
    env = OpenCartPoleEnv(score)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env
