"""The task registry: each task names its data recipe, its evaluation env and its defaults.

A task's `defaults` are section overrides layered under the workflow (for example the
paper's query schedule for that domain).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium

from opal_pipeline.data.schema import TransitionDataset


@dataclass(frozen=True)
class TaskSpec:
    """name: as used in workflows; generate(steps, seed, action_noise) -> dataset;
    make_env(seed) -> a gymnasium env with flat float32 observations whose reward is the
    task's ground truth; episode_steps: evaluation episode length."""

    name: str
    family: str
    description: str
    source: str
    generate: Callable[[int, int, float], TransitionDataset]
    make_env: Callable[[int | None], gymnasium.Env]
    episode_steps: int
    defaults: dict[str, Any] = field(default_factory=dict)


def _maze_task(name: str, maze: str, description: str) -> TaskSpec:
    from opal_pipeline.data import maze2d

    spec = maze2d.get_maze(maze)
    return TaskSpec(
        name=name,
        family="maze2d",
        description=description,
        source="generated: PointMaze waypoint controller to random goals (D4RL recipe)",
        generate=lambda steps, seed, noise: maze2d.generate_maze2d(maze, steps, seed, action_noise=noise),
        make_env=lambda seed: maze2d.make_maze2d_eval_env(maze, seed),
        episode_steps=spec.episode_length,
        # The paper's maze schedule: 5 initial pairs, 5 epochs, 1 query and 1 epoch per round.
        defaults={"reward": {"initial_pairs": 5, "initial_epochs": 5, "queries_per_round": 1,
                             "epochs_per_round": 1}},
    )


TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        _maze_task("maze2d-umaze", "umaze", "PointMaze U-maze, dense reward toward the far end of the U"),
    )
}


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task '{name}'; expected one of {sorted(TASKS)}") from None
