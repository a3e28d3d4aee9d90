"""MuJoCo locomotion data under a uniform random policy (D4RL's ``*-random`` recipe).

Episodes of gymnasium's ``HalfCheetah-v5`` / ``Hopper-v5`` start from the env's own
``reset_model`` (its reset noise) and apply actions drawn uniformly from [-1, 1]^A (float32)
until the env terminates (Hopper falls: ``terminals``) or 1000 steps pass (``timeouts``); the
next episode starts from a fresh reset.  The run stops after exactly `steps` transitions, the
last episode cut short (its last row a timeout).  ``gt_rewards`` is the env's step reward.

Speed: the random actions do not depend on the state, so whole chunks of an episode are open-
loop and are simulated by ``mujoco.rollout`` in C (several episodes per call, one thread),
~2-3x faster than stepping ``env.step`` from Python.  Observations, rewards and terminations
are then computed from the recorded states with the env's own formulas and constants
(a test checks them against ``env.step``).  Each episode draws its reset noise and actions from
its own generator (seed, episode index), so the data do not depend on the batching.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import mujoco
import numpy as np
from mujoco import rollout

from opal_pipeline.data.schema import TransitionDataset

MAX_EPISODE_STEPS = 1000


@dataclass(frozen=True)
class LocomotionSpec:
    """env_id: the gymnasium id; chunk: steps simulated per rollout call before the episodes'
    terminations are checked (1000 for envs that never terminate); batch: episodes per call."""

    env_id: str
    chunk: int
    batch: int


LOCOMOTION = {
    "halfcheetah": LocomotionSpec("HalfCheetah-v5", chunk=MAX_EPISODE_STEPS, batch=8),
    "hopper": LocomotionSpec("Hopper-v5", chunk=8, batch=64),
}


class Float32Observation(gymnasium.ObservationWrapper):
    """Casts a Box env's observations to float32 (shape unchanged)."""

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gymnasium.spaces.Box(
            space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(observation, dtype=np.float32)


def make_locomotion_env(env_id: str, seed: int | None = None) -> gymnasium.Env:
    """The gymnasium env `env_id` with its TimeLimit of 1000 and float32 observations."""
    env = Float32Observation(gymnasium.make(env_id, max_episode_steps=MAX_EPISODE_STEPS))
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


class _Physics:
    """The env's formulas applied to recorded states (qpos (T+1, nq), qvel (T+1, nv))."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.hopper = hasattr(env, "_healthy_z_range")
        self.dt = float(env.dt)

    def observe(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """(T, obs_dim) float64: qpos without the x coordinate, then qvel (Hopper: clipped)."""
        if self.hopper:
            qvel = np.clip(qvel, -10.0, 10.0)
        return np.concatenate([qpos[:, 1:], qvel], axis=1)

    def healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """(T,) bool: Hopper's is_healthy of each state (always True for HalfCheetah)."""
        if not self.hopper:
            return np.ones(len(qpos), dtype=bool)
        env = self.env
        z, angle = qpos[:, 1], qpos[:, 2]
        state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
        lo, hi = env._healthy_state_range
        zlo, zhi = env._healthy_z_range
        alo, ahi = env._healthy_angle_range
        return (
            np.all((lo < state) & (state < hi), axis=1)
            & (zlo < z) & (z < zhi) & (alo < angle) & (angle < ahi)
        )

    def reward(self, qpos: np.ndarray, healthy_after: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(T,) float64 rewards of T steps; qpos (T+1, nq); healthy_after (T,); actions (T, A)."""
        env = self.env
        x_velocity = (qpos[1:, 0] - qpos[:-1, 0]) / self.dt
        ctrl_cost = env._ctrl_cost_weight * np.sum(np.square(actions.astype(np.float64)), axis=1)
        reward = env._forward_reward_weight * x_velocity - ctrl_cost
        if self.hopper:
            reward = reward + healthy_after * env._healthy_reward
        return reward


def _reset_state(env: Any, rng: np.random.Generator, spec: int) -> np.ndarray:
    """The env's reset (mj_resetData + reset_model) with `rng`; returns the full state."""
    env.np_random = rng
    mujoco.mj_resetData(env.model, env.data)
    env.reset_model()
    state = np.empty(mujoco.mj_stateSize(env.model, spec))
    mujoco.mj_getState(env.model, env.data, state, spec)
    return state


def generate_locomotion_random(task: str, steps: int, seed: int) -> TransitionDataset:
    """`steps` transitions of `task` ('halfcheetah' or 'hopper') under a uniform random policy.

    Returns observations / next_observations (steps, obs_dim) float32, actions (steps, A)
    float32, terminals (falls), timeouts (1000 steps or the final cut), episode_ids =
    segment_ids = episode index, gt_rewards (steps,) float32 = the env's reward.
    ``next_observations[t] == observations[t + 1]`` inside an episode.
    """
    if steps <= 0:
        raise ValueError(f"steps is {steps}; expected a positive number of transitions")
    spec = LOCOMOTION[task]
    env = gymnasium.make(spec.env_id).unwrapped
    try:
        return _generate(env, spec, steps, seed)
    finally:
        env.close()


# Longer than 60 lines on purpose: one pass of the vectorised rollout loop, kept whole so it reads
# against the D4RL recipe it ports step by step (tests/data replay it against that loop).
def _generate(env: Any, spec: LocomotionSpec, steps: int, seed: int) -> TransitionDataset:
    model, data = env.model, env.data
    physics = _Physics(env)
    nq, nv, nu = model.nq, model.nv, model.nu
    frame_skip = int(env.frame_skip)
    state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    qpos_at = 1  # FULLPHYSICS = time, qpos, qvel, act, ...

    # A pool of up to `spec.batch` running episodes, refilled while the episodes started so far
    # (their lengths so far) hold fewer than `steps` transitions; each is capped at what could
    # still be needed when it starts.  Finished episodes are then laid out by index and cut.
    finished: dict[int, dict[str, Any]] = {}
    running: list[dict[str, Any]] = []
    next_episode = 0
    started = 0  # transitions simulated so far in the episodes started (a lower bound of their total)

    while True:
        while len(running) < spec.batch and started < steps:
            cap = min(MAX_EPISODE_STEPS, steps - started)
            rng = np.random.default_rng([seed, next_episode])
            state = _reset_state(env, rng, state_spec)
            actions = rng.uniform(-1.0, 1.0, size=(cap, nu)).astype(np.float32)
            running.append({"index": next_episode, "states": [state[None]], "actions": actions,
                            "t": 0, "cap": cap})
            next_episode += 1
        if not running:
            break
        k = min(spec.chunk, max(ep["cap"] - ep["t"] for ep in running))
        init = np.stack([ep["states"][-1][-1] for ep in running])
        ctrl = np.zeros((len(running), k, nu))
        for row, ep in enumerate(running):
            chunk = ep["actions"][ep["t"] : ep["t"] + k]
            ctrl[row, : len(chunk)] = chunk
        out, _ = rollout.rollout(model, data, init, np.repeat(ctrl, frame_skip, axis=1))
        out = out[:, frame_skip - 1 :: frame_skip]  # (B, k, nstate): the state after each env step
        still = []
        for row, ep in enumerate(running):
            n_new = min(k, ep["cap"] - ep["t"])
            new = out[row, :n_new]
            healthy = physics.healthy(new[:, qpos_at : qpos_at + nq],
                                      new[:, qpos_at + nq : qpos_at + nq + nv])
            falls = np.flatnonzero(~healthy)
            terminal = len(falls) > 0
            if terminal:
                n_new = int(falls[0]) + 1
            ep["states"].append(new[:n_new])
            ep["t"] += n_new
            started += n_new
            if terminal or ep["t"] >= ep["cap"]:
                finished[ep["index"]] = {"states": np.concatenate(ep["states"]),
                                         "actions": ep["actions"][: ep["t"]], "terminal": terminal}
            else:
                still.append(ep)
        running = still

    episodes, total = [], 0
    for index in range(next_episode):
        ep = finished[index]
        length = min(len(ep["actions"]), steps - total)
        terminal = ep["terminal"] and length == len(ep["actions"])
        episodes.append({"states": ep["states"][: length + 1], "actions": ep["actions"][:length],
                         "terminal": terminal})
        total += length
        if total >= steps:
            break

    parts = {key: [] for key in ("obs", "next", "actions", "rewards", "terminals", "timeouts", "ids")}
    for index, ep in enumerate(episodes):
        qpos = ep["states"][:, qpos_at : qpos_at + nq]
        qvel = ep["states"][:, qpos_at + nq : qpos_at + nq + nv]
        obs = physics.observe(qpos, qvel).astype(np.float32)
        length = len(ep["actions"])
        healthy = physics.healthy(qpos[1:], qvel[1:])
        terminals = np.zeros(length, dtype=bool)
        timeouts = np.zeros(length, dtype=bool)
        if ep["terminal"]:
            terminals[-1] = True
        else:
            timeouts[-1] = True
        parts["obs"].append(obs[:-1])
        parts["next"].append(obs[1:])
        parts["actions"].append(ep["actions"])
        parts["rewards"].append(physics.reward(qpos, healthy, ep["actions"]))
        parts["terminals"].append(terminals)
        parts["timeouts"].append(timeouts)
        parts["ids"].append(np.full(length, index, dtype=np.int64))
    ids = np.concatenate(parts["ids"])
    return TransitionDataset(
        observations=np.concatenate(parts["obs"]),
        actions=np.concatenate(parts["actions"]),
        next_observations=np.concatenate(parts["next"]),
        terminals=np.concatenate(parts["terminals"]),
        timeouts=np.concatenate(parts["timeouts"]),
        episode_ids=ids,
        segment_ids=ids.copy(),
        gt_rewards=np.concatenate(parts["rewards"]).astype(np.float32),
    )
