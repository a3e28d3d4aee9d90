"""What the page shows for one snippet, by the task's declared view (data/tasks.TaskView).

* maze and open-maze tasks: the snippet's path (x, y of next_observations) over the maze map,
  in map units (one cell = 1, row 0 at the top), with the start and the end marked;
* MuJoCo locomotion: a clip rendered offscreen (see `clips.py`), one sprite sheet per snippet;
* CartPole: the (x, theta) of every step, drawn as SVG frames by the page;
* anything else (ingested data without a renderer): the first observation dimensions as
  time series.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from opal_pipeline.store.keys import file_sha256

SERIES_DIMS = 6


@dataclass
class DatasetView:
    """A dataset file as the labeler sees it: its content hash, its task and how to draw it."""

    path: str
    sha: str
    task: str
    kind: str  # maze | clip | cartpole | series
    maze: str = ""
    env_id: str = ""
    _states: np.ndarray | None = field(default=None, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def states(self) -> np.ndarray:
        """(N, D) next_observations: the states the rewards are learned on."""
        with self._lock:
            if self._states is None:
                from opal_pipeline.data.schema import read_parquet

                self._states = read_parquet(Path(self.path)).next_observations
            return self._states

    def snippet(self, start: int, length: int) -> np.ndarray:
        states = self.states
        if start < 0 or start + length > len(states):
            raise ValueError(f"{self.path}: snippet [{start}, {start + length}) is outside the "
                             f"dataset's {len(states)} rows")
        return states[start: start + length]

    def clip_id(self, start: int, length: int) -> str:
        return f"{self.sha[:16]}-{int(start)}-{int(length)}"


def dataset_identity(path: Path) -> tuple[str, str]:
    """(sha256, task) of a dataset file: from its artifact manifest when it is a store artifact
    (no re-hash of a large file), else hashed here with no task."""
    manifest = path.parent / "manifest.json"
    if manifest.is_file():
        try:
            meta = json.loads(manifest.read_text())
            sha = meta["files"][path.name]["sha256"]
            return sha, str(meta.get("params", {}).get("task", ""))
        except (KeyError, ValueError, OSError):
            pass
    return file_sha256(path), ""


def open_view(path: Path | str, task: str = "") -> DatasetView:
    """The DatasetView of `path`; `task` overrides the task read from its manifest."""
    path = Path(path).resolve()
    sha, manifest_task = dataset_identity(path)
    task = task or manifest_task
    kind, maze, env_id = view_kind(task)
    return DatasetView(str(path), sha, task, kind, maze, env_id)


def view_kind(task: str) -> tuple[str, str, str]:
    """(kind, maze name, env id) for a task name, as its TaskView declares ('' or unknown -> series)."""
    from opal_pipeline.data.tasks import TASKS

    spec = TASKS.get(task)
    if spec is None:
        return "series", "", ""
    return spec.view.kind, spec.view.maze, spec.view.env_id


def maze_scene(maze: str, task: str) -> dict[str, Any]:
    """The maze map for the page: walls as (row, col) cells, the goal of goal-reaching tasks,
    the cells a constrained task forbids."""
    from opal_pipeline.data.maze2d import get_maze
    from opal_pipeline.data.tasks import TASKS

    spec = get_maze(maze)
    rows, cols = spec.shape
    walls = [[r, c] for r in range(rows) for c in range(cols) if spec.maze_map[r][c] == 1]
    view = TASKS[task].view if task in TASKS else None
    scene: dict[str, Any] = {"rows": rows, "cols": cols, "walls": walls, "goal": None, "blocked": []}
    if view is not None and view.goal:
        scene["goal"] = list(spec.goal_cell)
    if view is not None:
        scene["blocked"] = [list(c) for c in view.blocked]
    return scene


def maze_path(xy: np.ndarray, shape: tuple[int, int]) -> list[list[float]]:
    """(L, 2) world x, y -> map units [u, v]: u = x + W/2 (columns), v = H/2 - y (rows)."""
    rows, cols = shape
    xy = np.asarray(xy, dtype=np.float64)
    return [[round(float(x + cols / 2), 4), round(float(rows / 2 - y), 4)] for x, y in xy]


def snippet_payload(view: DatasetView, start: int, length: int) -> dict[str, Any]:
    """What the page needs to draw next_observations[start:start+length] of `view`."""
    states = view.snippet(start, length)
    if view.kind == "maze":
        from opal_pipeline.data.maze2d import get_maze

        return {"kind": "maze", "path": maze_path(states[:, :2], get_maze(view.maze).shape)}
    if view.kind == "clip":
        from opal_pipeline.labeling.clips import HEIGHT, WIDTH, sheet_geometry

        columns, rows = sheet_geometry(length)
        fps = _env_fps(view.env_id)
        clip = view.clip_id(start, length)
        return {"kind": "clip", "clip": clip, "url": f"/api/clip/{clip}.jpg", "frames": length, "columns": columns, "rows": rows, "width": WIDTH, "height": HEIGHT, "fps": fps}
    if view.kind == "cartpole":
        from opal_pipeline.data.cartpole import TAU, TRACK_HALF_WIDTH

        theta = np.arctan2(states[:, 3], states[:, 2])
        frames = [[round(float(x), 4), round(float(t), 4)] for x, t in zip(states[:, 0], theta)]
        return {"kind": "cartpole", "frames": frames, "fps": 1.0 / TAU, "track": TRACK_HALF_WIDTH}
    dims = min(states.shape[1], SERIES_DIMS)
    values = [[round(float(v), 4) if math.isfinite(v) else 0.0 for v in states[:, d]] for d in range(dims)]
    return {"kind": "series", "series": values, "dims": dims, "total_dims": int(states.shape[1])}


_FPS: dict[str, float] = {"HalfCheetah-v5": 20.0, "Hopper-v5": 125.0}
"""1 / env.dt of each locomotion env (frame_skip x timestep): 5 x 0.01 s and 4 x 0.002 s."""


def _env_fps(env_id: str) -> float:
    return _FPS.get(env_id, 20.0)
