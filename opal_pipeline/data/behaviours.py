"""Supervisor scores for the paper's new maze tasks (section 5.3.1 and 5.3.2), their evaluation
env and hand-written reference controllers.

Every score is a per-transition function ``score(observations, actions, next_observations)``
of arrays (N, 4), (N, 2), (N, 4) -> (N,) float32 that reads the PointMaze state
``(x, y, vx, vy)`` of ``next_observations`` (metres, m/s; the maze centre is (0, 0), x to the
right, y up).  The same function is the dataset's ``gt_rewards`` (what the synthetic oracle
compares) and the evaluation env's step reward.

Constrained medium maze (5.3.1)
    ``exp(-||xy - goal||) - CONSTRAINT_PENALTY * inside(xy)``: D4RL's dense reward toward the
    medium maze's goal cell (6, 6) minus a penalty of 1.0 per step whose new position lies in
    the constraint region: cell (3, 3) of the medium maze, the free cell just up-left of the
    maze's centre (the box x in [-1, 0], y in [0, 1]).  The shortest path from the left half
    of the maze to the goal runs through it; the detour around the bottom (via row 6) avoids
    it.  Every path to the goal passes the centre cell (4, 4), so that cell is not in the region.

Open maze (5.3.2): the 5 x 3 m arena of D4RL's maze2d-open (x in [-2.5, 2.5], y in [-1.5, 1.5]).
    * ``ccw-orbit`` / ``cw-orbit``: ``s * omega * band(r)``, where ``r = ||xy||``,
      ``omega = (x vy - y vx) / max(r, 0.2)^2`` is the angular velocity (rad/s) about the arena
      centre (positive counter-clockwise), ``band = exp(-(r - 1)^2 / (2 * 0.35^2))`` prefers
      orbits of radius 1 m, and ``s = +1`` (ccw) or ``-1`` (cw).
    * ``digit2``, ``z``: ``closeness * min(speed / 1.5, 1)``: ``closeness = exp(-d^2 / (2 *
      0.2^2))`` with ``d`` the distance to the drawn stroke (DIGIT2_STROKE, Z_STROKE below),
      times the speed, so the best behaviour patrols along the shape rather than parking on it.
    * ``top``: ``sigmoid((y - 0.5) / 0.1)``: being in the top row of cells (y > 0.5).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from opal_pipeline.data.maze2d import (
    MAZES,
    Maze2dEvalEnv,
    MazeSpec,
    get_maze,
)
from opal_pipeline.data.waypoint_controller import WaypointController

Score = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""score(observations (N, D), actions (N, A), next_observations (N, D)) -> (N,) float32."""

CONSTRAINT_CELLS = ((3, 3),)
"""(row, col) cells of the medium maze that form the constraint region."""
CONSTRAINT_BOX = (-1.0, 0.0, 0.0, 1.0)
"""The constraint region as (x_min, x_max, y_min, y_max): exactly cell (3, 3)."""
CONSTRAINT_PENALTY = 1.0
"""Penalty per step inside the constraint region (the goal reward is at most 1 per step)."""

ORBIT_RADIUS = 1.0
ORBIT_BAND = 0.35
ORBIT_MIN_RADIUS = 0.2
STROKE_WIDTH = 0.2
STROKE_SPEED = 1.5
TOP_Y = 0.5
TOP_SOFTNESS = 0.1

DIGIT2_STROKE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, 0.0], [-1.0, 0.0], [-1.0, -1.0], [1.0, -1.0]])
"""(6, 2) a seven-segment '2': top bar, upper right, middle bar, lower left, bottom bar."""
Z_STROKE = np.array([[-1.5, 1.0], [1.5, 1.0], [-1.5, -1.0], [1.5, -1.0]])
"""(4, 2) a 'Z': top bar left to right, diagonal down to the left, bottom bar."""


def _xyv(next_observations: np.ndarray) -> tuple[np.ndarray, ...]:
    s = np.asarray(next_observations, dtype=np.float64)
    return s[:, 0], s[:, 1], s[:, 2], s[:, 3]


def in_constraint_region(xy: np.ndarray) -> np.ndarray:
    """(N,) bool: the points xy (N, 2) lie in CONSTRAINT_BOX."""
    x0, x1, y0, y1 = CONSTRAINT_BOX
    xy = np.asarray(xy, dtype=np.float64)
    return (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)


def constrained_medium_score(observations: np.ndarray, actions: np.ndarray,
                             next_observations: np.ndarray) -> np.ndarray:
    """(N,) float32 goal reward of the medium maze minus CONSTRAINT_PENALTY inside the region."""
    goal = MAZES["medium"].gt_reward(next_observations).astype(np.float64)
    inside = in_constraint_region(np.asarray(next_observations)[:, :2])
    return (goal - CONSTRAINT_PENALTY * inside).astype(np.float32)


def orbit_score(next_observations: np.ndarray, direction: float) -> np.ndarray:
    """(N,) float32 ``direction * omega * band(r)``; direction +1 = counter-clockwise."""
    x, y, vx, vy = _xyv(next_observations)
    r = np.hypot(x, y)
    omega = (x * vy - y * vx) / np.maximum(r, ORBIT_MIN_RADIUS) ** 2
    band = np.exp(-0.5 * ((r - ORBIT_RADIUS) / ORBIT_BAND) ** 2)
    return (direction * omega * band).astype(np.float32)


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(N,) float64 distance from points (N, 2) to the polyline (M, 2) (M - 1 segments)."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    a, b = polyline[:-1][None], polyline[1:][None]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(p - nearest, axis=-1).min(axis=1)


def stroke_score(next_observations: np.ndarray, stroke: np.ndarray) -> np.ndarray:
    """(N,) float32 closeness to `stroke` (M, 2) times min(speed / STROKE_SPEED, 1)."""
    x, y, vx, vy = _xyv(next_observations)
    d = polyline_distance(np.stack([x, y], axis=1), stroke)
    closeness = np.exp(-0.5 * (d / STROKE_WIDTH) ** 2)
    return (closeness * np.minimum(np.hypot(vx, vy) / STROKE_SPEED, 1.0)).astype(np.float32)


def top_score(next_observations: np.ndarray) -> np.ndarray:
    """(N,) float32 sigmoid((y - 0.5) / 0.1): 1 in the top row of the open arena."""
    y = np.asarray(next_observations, dtype=np.float64)[:, 1]
    return (1.0 / (1.0 + np.exp(-(y - TOP_Y) / TOP_SOFTNESS))).astype(np.float32)


def _on_next(fn: Callable[[np.ndarray], np.ndarray]) -> Score:
    def score(observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
        return fn(next_observations)

    return score


OPEN_MAZE_SCORES: dict[str, Score] = {
    "ccw-orbit": _on_next(lambda s: orbit_score(s, +1.0)),
    "cw-orbit": _on_next(lambda s: orbit_score(s, -1.0)),
    "digit2": _on_next(lambda s: stroke_score(s, DIGIT2_STROKE)),
    "top": _on_next(top_score),
    "z": _on_next(lambda s: stroke_score(s, Z_STROKE)),
}
"""Behaviour name -> score, for the open-maze tasks ``open-maze-<name>``."""


class ScoredMazeEnv(Maze2dEvalEnv):
    """A Maze2dEvalEnv whose step reward is ``score(obs, action, next_obs)`` of a supervisor.

    observation: (4,) float32 (x, y, vx, vy); action: (2,) float32 in [-1, 1]; resets as
    Maze2dEvalEnv (a random free cell); truncates after `episode_length` steps (default: the
    maze's own); never terminates.
    """

    def __init__(self, maze: str | MazeSpec, score: Score, episode_length: int | None = None) -> None:
        super().__init__(maze)
        self._score = score
        if episode_length is not None:
            self.max_episode_steps = int(episode_length)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply `action` (2,); the reward is the supervisor's score of the transition."""
        before = self._obs()
        clipped = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        obs, _, terminated, truncated, info = super().step(clipped)
        reward = float(self._score(before[None], clipped[None], obs[None])[0])
        return obs, reward, terminated, truncated, info


def make_scored_maze_env(maze: str, score: Score, seed: int | None = None,
                         episode_length: int | None = None) -> ScoredMazeEnv:
    """A ScoredMazeEnv; with `seed` its generators are seeded (as make_maze2d_eval_env)."""
    env = ScoredMazeEnv(maze, score, episode_length)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


# ------------------------------------------------------------------ reference controllers

Controller = Callable[[np.ndarray], np.ndarray]
"""controller(observation (4,)) -> action (2,) float32; one per episode (it may keep state)."""


def goal_controller(maze: str, goal_xy: np.ndarray, blocked: tuple[tuple[int, int], ...] = ()) -> Controller:
    """The D4RL waypoint controller driving to `goal_xy` (2,), treating `blocked` cells as walls."""
    spec = get_maze(maze)
    grid = [list(row) for row in spec.maze_map]
    for row, col in blocked:
        grid[row][col] = 1
    controller = WaypointController(grid)
    controller.set_goal(np.asarray(goal_xy, dtype=np.float64))

    def act(observation: np.ndarray) -> np.ndarray:
        x, y, vx, vy = (float(v) for v in observation[:4])
        return np.array(controller.action(x, y, vx, vy), dtype=np.float32)

    return act


def resample_path(points: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """(K, 2) points every `spacing` metres along the polyline points (M, 2)."""
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.asarray(out)


def pursuit_controller(path: np.ndarray, lookahead: int = 8, p_gain: float = 10.0,
                       d_gain: float = -1.0, window: int = 20) -> Controller:
    """Follow `path` (K, 2) (densely sampled, cyclic: the last point leads back to the first)
    with a PD law toward the point `lookahead` samples past the nearest one; the nearest point
    is searched within `window` samples ahead of the last one, so progress is monotone."""
    state = {"i": None}
    k = len(path)

    def act(observation: np.ndarray) -> np.ndarray:
        pos = np.asarray(observation[:2], dtype=np.float64)
        vel = np.asarray(observation[2:4], dtype=np.float64)
        if state["i"] is None:
            state["i"] = int(np.argmin(np.linalg.norm(path - pos, axis=1)))
        else:
            idx = (state["i"] + np.arange(window)) % k
            state["i"] = int(idx[np.argmin(np.linalg.norm(path[idx] - pos, axis=1))])
        target = path[(state["i"] + lookahead) % k]
        return np.clip(p_gain * (target - pos) + d_gain * vel, -1.0, 1.0).astype(np.float32)

    return act


def behaviour_controller(name: str) -> Controller:
    """A hand-written controller for open-maze behaviour `name` (the 'controller' reference)."""
    if name in ("ccw-orbit", "cw-orbit"):
        angles = np.linspace(0.0, 2 * np.pi, 126, endpoint=False)
        if name == "cw-orbit":
            angles = -angles
        circle = ORBIT_RADIUS * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        return pursuit_controller(circle)
    if name in ("digit2", "z"):
        stroke = resample_path(DIGIT2_STROKE if name == "digit2" else Z_STROKE)
        return pursuit_controller(np.concatenate([stroke, stroke[::-1][1:-1]]))  # there and back
    if name == "top":
        return goal_controller("open", np.array([0.0, 1.0]))
    raise ValueError(f"unknown open-maze behaviour {name!r}; expected one of {sorted(OPEN_MAZE_SCORES)}")
