"""maze2d: D4RL-style offline data from a noisy waypoint controller, and the evaluation env.

The data are made the way D4RL made maze2d (``scripts/generation/generate_maze2d_datasets.py``):
one long continuing run of the gymnasium-robotics PointMaze ball; a waypoint controller drives
toward a random free goal cell, Gaussian noise (std 0.5) is added to every action; when the goal
is reached or its time budget runs out a new random goal is drawn and the run goes on without a
reset.  The ground-truth reward is D4RL's dense maze2d reward toward one fixed, held-out goal:
``r = exp(-||xy(s_{t+1}) - goal_xy||)``.

Physics: the ball is stepped through MuJoCo directly, exactly as ``PointEnv.step`` does it
(clip the action to [-1, 1], clip the velocity to [-5, 5], ``mj_step``), which is bit-for-bit
the same trajectory as ``env.step`` at ~3x the speed.  One step is 0.01 s.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import gymnasium
import mujoco
import numpy as np

from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.data.waypoint_controller import D4RLWaypointController, cell_to_xy, free_mask

# The maps of gymnasium_robotics.envs.maze.maps (1 = wall, 0 = free), copied here so that
# reading a MazeSpec does not import gymnasium-robotics; a test checks that they agree.
U_MAZE = (
    (1, 1, 1, 1, 1),
    (1, 0, 0, 0, 1),
    (1, 1, 1, 0, 1),
    (1, 0, 0, 0, 1),
    (1, 1, 1, 1, 1),
)
MEDIUM_MAZE = (
    (1, 1, 1, 1, 1, 1, 1, 1),
    (1, 0, 0, 1, 1, 0, 0, 1),
    (1, 0, 0, 1, 0, 0, 0, 1),
    (1, 1, 0, 0, 0, 1, 1, 1),
    (1, 0, 0, 1, 0, 0, 0, 1),
    (1, 0, 1, 0, 0, 1, 0, 1),
    (1, 0, 0, 0, 1, 0, 0, 1),
    (1, 1, 1, 1, 1, 1, 1, 1),
)
OPEN = (
    (1, 1, 1, 1, 1, 1, 1),
    (1, 0, 0, 0, 0, 0, 1),
    (1, 0, 0, 0, 0, 0, 1),
    (1, 0, 0, 0, 0, 0, 1),
    (1, 1, 1, 1, 1, 1, 1),
)

RESET_NOISE = 0.1
"""Uniform noise (m, per axis) added to a free cell's centre for a reset (D4RL's ``reset_model``)."""
RESET_VELOCITY = 0.1
"""Std (m/s) of the Gaussian initial velocity of a reset (D4RL's ``init_qvel + randn * .1``)."""
GOAL_NOISE = 0.1
"""Uniform noise (m, per axis) added to a random goal cell's centre (D4RL's ``set_target``)."""
VELOCITY_LIMIT = 5.0
"""PointEnv clips the ball's velocity to [-5, 5] m/s before every step."""
SUCCESS_RADIUS = 0.45
"""gymnasium-robotics' success distance (m), reported in the eval env's info."""


def maze_gt_reward(next_observations: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    """D4RL's dense maze2d reward: (N,) float32 ``exp(-||next_observations[:, :2] - goal_xy||)``.

    next_observations: (N, D >= 2), the first two columns the ball's (x, y); goal_xy: (2,).
    """
    xy = np.asarray(next_observations, dtype=np.float64)[:, :2]
    distance = np.linalg.norm(xy - np.asarray(goal_xy, dtype=np.float64), axis=1)
    return np.exp(-distance).astype(np.float32)


@dataclass(frozen=True)
class MazeSpec:
    """One maze: its map, the held-out evaluation goal and the evaluation episode length.

    maze_map: H x W grid, 1 = wall, 0 = free (gymnasium-robotics' layout: row 0 is the top,
    at the largest y).  goal_cell: (row, col) of the fixed goal the GT reward points to.
    """

    name: str
    maze_map: tuple[tuple[int, ...], ...]
    goal_cell: tuple[int, int]
    episode_length: int

    @cached_property
    def free(self) -> np.ndarray:
        """(H, W) bool: True on free cells."""
        return free_mask(self.maze_map)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): rows and columns of the map."""
        return len(self.maze_map), len(self.maze_map[0])

    @cached_property
    def free_cells(self) -> np.ndarray:
        """(K, 2) int64: (row, col) of every free cell, row-major."""
        return np.argwhere(self.free).astype(np.int64)

    def cell_xy(self, cell: tuple[int, int] | np.ndarray) -> np.ndarray:
        """(2,) float64 centre (x, y) of cell (row, col), as ``maze.cell_rowcol_to_xy``."""
        return cell_to_xy(cell, self.shape)

    def xy_cell(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) int64 (row, col) of the cells containing the points xy: (N, 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        rows, cols = self.shape
        return np.stack(
            [np.floor(rows / 2 - xy[:, 1]), np.floor(xy[:, 0] + cols / 2)], axis=1
        ).astype(np.int64)

    @property
    def goal_xy(self) -> np.ndarray:
        """(2,) float64: centre of the held-out goal cell."""
        return self.cell_xy(self.goal_cell)

    def gt_reward(self, next_observations: np.ndarray) -> np.ndarray:
        """(N,) float32 dense reward toward this maze's held-out goal; next_observations (N, 4)."""
        return maze_gt_reward(next_observations, self.goal_xy)


MAZES: dict[str, MazeSpec] = {
    # D4RL maze2d-umaze: the goal 'G' at the end of the upper arm of the U.
    "umaze": MazeSpec("umaze", U_MAZE, goal_cell=(1, 1), episode_length=300),
    # D4RL maze2d-medium: the goal 'G' in the bottom-right corner region.
    "medium": MazeSpec("medium", MEDIUM_MAZE, goal_cell=(6, 6), episode_length=600),
    # D4RL maze2d-open: the goal 'G' in the middle of the arena.
    "open": MazeSpec("open", OPEN, goal_cell=(2, 3), episode_length=150),
}


def get_maze(maze: str | MazeSpec) -> MazeSpec:
    """The MazeSpec named `maze` (or `maze` itself); ValueError listing the names otherwise."""
    if isinstance(maze, MazeSpec):
        return maze
    if maze not in MAZES:
        raise ValueError(f"unknown maze {maze!r}; expected one of {sorted(MAZES)}")
    return MAZES[maze]


def make_point_maze(spec: MazeSpec) -> Any:
    """The unwrapped gymnasium-robotics ``PointMazeEnv`` for `spec` (continuing task).

    gymnasium-robotics writes the generated MJCF to a temporary file in the temp folder and
    never deletes it; it is only needed while the model is loaded, so it is removed here.
    """
    from opal_pipeline.data.robotics import quiet_import_gymnasium_robotics

    quiet_import_gymnasium_robotics()
    from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

    env = PointMazeEnv(
        maze_map=[list(row) for row in spec.maze_map], continuing_task=True, reset_target=False
    )
    try:
        os.remove(env.tmp_xml_file_path)
    except OSError:
        pass
    return env


@lru_cache(maxsize=None)
def compiled_maze_model(maze_map: tuple[tuple[int, ...], ...]) -> Any:
    """The compiled ``mujoco.MjModel`` of the PointMaze `maze_map`, built once per process.

    Building a PointMaze env writes and compiles its MJCF (~0.1-0.3 s here, some 1,500 env
    steps' worth); an evaluate stage needs one env per episode.  The model is only read by
    ``mj_step`` / ``mj_forward`` (the state lives in ``MjData``), so every env of a process
    shares it and makes its own ``MjData`` (~0.5 ms).  Never modify the returned model.
    """
    env = make_point_maze(MazeSpec("compile", maze_map, (0, 0), 1))
    model = env.model
    env.close()
    return model


def _place_ball(model: Any, data: Any, xy: np.ndarray, velocity: np.ndarray | None = None) -> None:
    """Reset the simulation with the ball at `xy` (2,), moving at `velocity` (2,; default at rest)."""
    mujoco.mj_resetData(model, data)
    data.qpos[:2] = xy
    data.qvel[:] = 0.0 if velocity is None else velocity
    mujoco.mj_forward(model, data)


def _physics_step(model: Any, data: Any, action: np.ndarray) -> None:
    """One ``PointEnv.step``: action (2,) already in [-1, 1]; clip velocity; ``mj_step``."""
    np.clip(data.qvel, -VELOCITY_LIMIT, VELOCITY_LIMIT, out=data.qvel)
    data.ctrl[:] = action
    mujoco.mj_step(model, data)


# Longer than 60 lines on purpose: D4RL's maze2d generator loop ported rule for rule, in its order,
# so a reader can hold it against scripts/generation/generate_maze2d_datasets.py (a test replays it).
def generate_maze2d(
    maze: str | MazeSpec,
    n_steps: int,
    seed: int,
    action_noise: float = 0.5,
    max_segment_steps: int | None = None,
) -> TransitionDataset:
    """One continuing noisy waypoint-controller run of `n_steps` transitions in `maze`, made
    as D4RL's ``scripts/generation/generate_maze2d_datasets.py --noisy`` makes maze2d.

    The ball starts in a random free cell (+-RESET_NOISE, velocity N(0, RESET_VELOCITY^2)),
    heading for a random free cell's centre +-GOAL_NOISE. At row t, `D4RLWaypointController`
    gives (action, solved) for observations[t]; the action plus N(0, action_noise^2), clipped
    to [-1, 1] and rounded to float32, is applied. Row t ends its segment (``timeouts[t]``)
    when the controller reports solved or the segment already holds `max_segment_steps` rows
    before it (``ts >= max_episode_steps``: default the maze's evaluation length, 300 / 600);
    the next goal is drawn and the run goes on with no reset, so
    ``next_observations[t] == observations[t + 1]`` for every t (D4RL's script records the
    pre-step observation again on the row after a switch; that artefact is not copied).
    ``terminals`` are all False, ``episode_ids`` all 0, ``segment_ids`` count the goals,
    ``gt_rewards`` = ``spec.gt_reward(next_observations)``.

    Returns arrays: observations, next_observations (n_steps, 4) float32 (x, y, vx, vy);
    actions (n_steps, 2) float32. Bit-for-bit reproducible from `seed`.
    """
    spec = get_maze(maze)
    if n_steps <= 0:
        raise ValueError(f"n_steps is {n_steps}; expected a positive number of transitions")
    budget = spec.episode_length if max_segment_steps is None else int(max_segment_steps)
    if budget <= 0:
        raise ValueError(f"max_segment_steps is {budget}; expected a positive number of steps")
    rng = np.random.default_rng(seed)
    controller = D4RLWaypointController(spec.maze_map, rng)
    cells = spec.free_cells

    def random_goal() -> np.ndarray:  # D4RL's MazeEnv.set_target()
        return spec.cell_xy(cells[rng.integers(len(cells))]) + rng.uniform(-GOAL_NOISE, GOAL_NOISE, size=2)

    states = np.empty((n_steps + 1, 4), dtype=np.float64)
    actions = np.empty((n_steps, 2), dtype=np.float32)
    timeouts = np.zeros(n_steps, dtype=bool)
    segment_ids = np.empty(n_steps, dtype=np.int64)

    env = make_point_maze(spec)
    try:
        model, data = env.model, env.data
        target = random_goal()
        xy, velocity = random_reset(spec, rng)
        _place_ball(model, data, xy, velocity)
        noise = rng.standard_normal((n_steps, 2)) * action_noise
        states[0, :2], states[0, 2:] = data.qpos, data.qvel
        segment, ts = 0, 0
        qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
        for t in range(n_steps):
            (ax, ay), done = controller.get_action(states[t, :2], states[t, 2:], target)
            nx, ny = noise[t].tolist()
            action = actions[t]
            action[0] = min(1.0, max(-1.0, ax + nx))
            action[1] = min(1.0, max(-1.0, ay + ny))
            done = done or ts >= budget
            np.clip(qvel, -VELOCITY_LIMIT, VELOCITY_LIMIT, out=qvel)  # PointEnv.step, inlined
            ctrl[:] = action
            mujoco.mj_step(model, data)
            state = states[t + 1]
            state[:2] = qpos
            state[2:] = qvel
            segment_ids[t], timeouts[t] = segment, done
            ts += 1
            if done:
                target, ts, segment = random_goal(), 0, segment + 1
    finally:
        env.close()

    next_observations = states[1:].astype(np.float32)
    return TransitionDataset(
        observations=states[:-1].astype(np.float32),
        actions=actions,
        next_observations=next_observations,
        terminals=np.zeros(n_steps, dtype=bool),
        timeouts=timeouts,
        episode_ids=np.zeros(n_steps, dtype=np.int64),
        segment_ids=segment_ids,
        gt_rewards=spec.gt_reward(states[1:]),
    )


def random_reset(spec: MazeSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """D4RL's ``MazeEnv.reset_model``: ((2,) a random free cell's centre + U(-0.1, 0.1) per
    axis, (2,) velocity N(0, 0.1^2))."""
    cells = spec.free_cells
    xy = spec.cell_xy(cells[rng.integers(len(cells))]) + rng.uniform(-RESET_NOISE, RESET_NOISE, 2)
    return xy, rng.normal(0.0, RESET_VELOCITY, 2)


class Maze2dEvalEnv(gymnasium.Env):
    """Evaluation env: the PointMaze ball with the dense reward toward the held-out goal.

    observation: (4,) float32 (x, y, vx, vy); action: (2,) float32 force in [-1, 1].
    ``reset`` puts the ball in a uniformly random free cell plus U(-0.1, 0.1) per axis with
    velocity N(0, 0.1^2) (D4RL's ``reset_model``); ``step`` returns ``spec.gt_reward`` of the new state, never terminates and
    truncates after ``spec.episode_length`` steps.  info: ``distance`` to the goal (m) and
    ``success`` (distance <= 0.45, gymnasium-robotics' criterion).
    """

    metadata = {"render_modes": []}

    def __init__(self, maze: str | MazeSpec) -> None:
        self.spec_maze = get_maze(maze)
        self._model = compiled_maze_model(self.spec_maze.maze_map)  # shared, read-only
        self._data = mujoco.MjData(self._model)
        self._goal_xy = self.spec_maze.goal_xy
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.max_episode_steps = self.spec_maze.episode_length
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._data.qpos, self._data.qvel]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; `seed` reseeds ``self.np_random``. Returns (obs (4,), info)."""
        super().reset(seed=seed)
        xy, velocity = random_reset(self.spec_maze, self.np_random)
        _place_ball(self._model, self._data, xy, velocity)
        self._t = 0
        return self._obs(), {"distance": self._distance()}

    def _distance(self) -> float:
        return math.dist(self._data.qpos[:2].tolist(), self._goal_xy.tolist())

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply `action` (2,) (clipped to [-1, 1]) for one 0.01 s step."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        _physics_step(self._model, self._data, action)
        self._t += 1
        distance = self._distance()
        reward = math.exp(-distance)
        truncated = self._t >= self.max_episode_steps
        info = {"distance": distance, "success": distance <= SUCCESS_RADIUS}
        return self._obs(), reward, False, truncated, info

    def close(self) -> None:
        """Nothing to release: the model is shared and the MjData is freed with the env."""


def make_maze2d_eval_env(maze: str | MazeSpec, seed: int | None = None) -> Maze2dEvalEnv:
    """A Maze2dEvalEnv for `maze`; with `seed`, its generators are seeded (the first
    ``reset()`` then needs no seed and later resets continue the same stream)."""
    env = Maze2dEvalEnv(maze)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env
