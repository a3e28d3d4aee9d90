"""Roll a trained policy out and keep the states (and, for clips, rendered frames).

Stage code keeps only returns; a report wants the paths. Episode e resets with seed
`seed + e`, as the evaluate stage does, so the starts match the evaluated episodes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium
import numpy as np

from opal_pipeline.reporting.collect import CellResult
from opal_pipeline.stages.policy import load_policy


@dataclass
class Trajectory:
    observations: np.ndarray  # (T + 1, D): the start state, then every state reached
    ret: float  # the env's (ground-truth) reward summed
    frames: list[np.ndarray] = field(default_factory=list)


def rollouts(env: gymnasium.Env, act: Callable[[np.ndarray], np.ndarray], episodes: int, seed: int,
             max_steps: int) -> list[Trajectory]:
    """`episodes` episodes, one after another in `env` (episode e resets with seed + e)."""
    paths = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed + e)
        states, total = [np.asarray(obs, dtype=np.float32)], 0.0
        for _ in range(max_steps):
            obs, reward, terminated, truncated, _ = env.step(act(states[-1][None])[0])
            states.append(np.asarray(obs, dtype=np.float32))
            total += float(reward)
            if terminated or truncated:
                break
        paths.append(Trajectory(np.stack(states), total))
    return paths


def rendered_rollout(env: gymnasium.Env, act: Callable[[np.ndarray], np.ndarray], seed: int, max_steps: int,
                     render: Callable[[gymnasium.Env, np.ndarray], np.ndarray], every: int = 1) -> Trajectory:
    """One episode from reset(seed), with `render(env, obs)` -> (H, W, 3) every `every` steps."""
    obs, _ = env.reset(seed=seed)
    states, frames, total = [np.asarray(obs, dtype=np.float32)], [render(env, obs)], 0.0
    for t in range(max_steps):
        action = act(np.asarray(obs, dtype=np.float32)[None])[0]
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        states.append(np.asarray(obs, dtype=np.float32))
        if (t + 1) % every == 0:
            frames.append(render(env, obs))
        if terminated or truncated:
            break
    return Trajectory(np.stack(states), total, frames)


def best_cell(cells: list[CellResult]) -> CellResult | None:
    """The cell with a trained policy and the highest evaluated return (any policy if none
    is evaluated yet); None when no cell has a policy."""
    with_policy = [c for c in cells if c.artifacts.get("policy") is not None]
    if not with_policy:
        return None
    return max(with_policy, key=lambda c: (np.isfinite(c.raw_return), np.nan_to_num(c.raw_return, nan=-np.inf)))


def policy_of(cell: CellResult) -> Any:
    return load_policy(cell.artifacts["policy"].path)
