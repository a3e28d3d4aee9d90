"""Reference returns for normalised scores, measured in a task's own evaluation env.

D4RL's published reference scores do not apply here: the data and envs are regenerated
(gymnasium v5 MuJoCo, gymnasium-robotics PointMaze, our own CartPole), so each TaskSpec carries
numbers measured with ``measure_reference_scores`` (see ``opal-pipe datasets list``).
"""

from __future__ import annotations

import numpy as np

from opal_pipeline.data.tasks import TaskSpec, get_task


def _episode_return(env, act, seed: int, max_steps: int) -> float:
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(max_steps):
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total += float(reward)
        if terminated or truncated:
            break
    return total


def measure_reference_scores(task: TaskSpec | str, episodes: int = 20, seed: int = 0) -> dict[str, float]:
    """Mean return over `episodes` evaluation episodes (episode e resets with seed + e, as the
    evaluate stage does) of a uniform random policy ("random", actions from
    ``default_rng(seed)``) and, if the task has one, of its hand-written controller
    ("controller").  Returns {"random": float[, "controller": float]}."""
    task = get_task(task) if isinstance(task, str) else task
    env = task.make_env(None)
    try:
        rng = np.random.default_rng(seed)
        low, high = env.action_space.low, env.action_space.high

        def random_act(obs: np.ndarray) -> np.ndarray:
            return rng.uniform(low, high).astype(np.float32)

        scores = {"random": float(np.mean([_episode_return(env, random_act, seed + e, task.episode_steps)
                                           for e in range(episodes)]))}
        if task.make_controller is not None:
            returns = [_episode_return(env, task.make_controller(), seed + e, task.episode_steps)
                       for e in range(episodes)]
            scores["controller"] = float(np.mean(returns))
        return scores
    finally:
        env.close()
