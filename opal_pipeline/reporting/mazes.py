"""Maze figures for the maze2d and open-maze tasks.

- reward heat maps: the ground truth and each query method's learned reward (last round,
  first seed) on a grid of (x, y) at rest (zero velocity); a task whose ground truth is zero
  at rest (orbits, strokes: it scores motion) is drawn as the mean over the dataset's states
  in each bin instead, for the ground truth and the learned rewards alike;
- the chosen queries (the paper's Figure 2): each active query's two snippets over the maze,
  the preferred one blue, the other red;
- policy rollouts from random starts (the paper's Figure 5): start o, end x.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow.parquet as pq
import torch

from opal_pipeline.data.maze2d import MazeSpec
from opal_pipeline.data.schema import TransitionDataset, read_parquet
from opal_pipeline.data.tasks import get_task
from opal_pipeline.reporting.collect import CellResult, SweepResults
from opal_pipeline.reporting.items import Item, slug
from opal_pipeline.reporting.style import colour, new_figure, save
from opal_pipeline.reporting.trajectories import best_cell, policy_of, rollouts
from opal_pipeline.stages.dataset import DATASET_FILE
from opal_pipeline.stages.reward import LABELS_FILE, load_reward_model

GRID = 100  # heat map bins per axis over the whole map
MAX_QUERIES = 10
BIN_PER_METRE = 5  # bins of 0.2 m for the dataset-mean heat maps
ROLLOUT_EPISODES = 8


def maze_of(task: str | dict) -> MazeSpec | None:
    """The MazeSpec a maze task's evaluation env runs on (None for a task not shown as a maze)."""
    spec = get_task(task)
    if spec.view.kind != "maze":
        return None
    env = spec.make_env(None)
    try:
        return getattr(env.unwrapped, "spec_maze", None)
    finally:
        env.close()


def extent(maze: MazeSpec) -> tuple[float, float, float, float]:
    rows, cols = maze.shape
    return -cols / 2, cols / 2, -rows / 2, rows / 2


def draw_maze(ax, maze: MazeSpec, goal: bool = False) -> None:
    """Walls as dark squares (row 0 at the top), the held-out goal as a star if `goal`."""
    walls = np.ma.masked_where(maze.free, np.ones(maze.shape))
    ax.imshow(walls, extent=extent(maze), cmap="Greys", vmin=0, vmax=1.3, interpolation="nearest", zorder=2)
    if goal:
        ax.plot(*maze.goal_xy, marker="*", ms=14, color="gold", mec="black", zorder=5)
    x0, x1, y0, y1 = extent(maze)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def grid_states(maze: MazeSpec, n: int = GRID) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 4) states (x, y, 0, 0) at bin centres over the map, and (n, n) bool free mask
    (row 0 = the largest y, as imshow draws it)."""
    x0, x1, y0, y1 = extent(maze)
    xs = x0 + (np.arange(n) + 0.5) * (x1 - x0) / n
    ys = y1 - (np.arange(n) + 0.5) * (y1 - y0) / n
    gx, gy = np.meshgrid(xs, ys)
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    cells = maze.xy_cell(xy)
    free = maze.free[cells[:, 0], cells[:, 1]].reshape(n, n)
    states = np.concatenate([xy, np.zeros_like(xy)], 1).astype(np.float32)
    return states, free


def binned_mean(maze: MazeSpec, xy: np.ndarray, values: np.ndarray, per_metre: int = BIN_PER_METRE) -> np.ndarray:
    """(rows, cols) mean of `values` over the points `xy` in each bin of 1/per_metre m (NaN
    where none), in imshow order (row 0 = the largest y)."""
    x0, x1, y0, y1 = extent(maze)
    rows, cols = maze.shape
    edges = (np.linspace(x0, x1, cols * per_metre + 1), np.linspace(y0, y1, rows * per_metre + 1))
    total, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=edges, weights=values)
    count, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=edges)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    return mean.T[::-1]  # histogram2d is (x, y); imshow wants (row = top y, col = x)


class DataCache:
    """Datasets read once per report (several figures need the same one)."""

    def __init__(self) -> None:
        self._data: dict[str, TransitionDataset] = {}

    def get(self, cell: CellResult) -> TransitionDataset | None:
        art = cell.artifacts.get("dataset")
        if art is None:
            return None
        if art.key not in self._data:
            self._data[art.key] = read_parquet(art.file(DATASET_FILE))
        return self._data[art.key]


def gt_score(results: SweepResults, task: str) -> Callable | None:
    """The task's ground truth score(obs, act, next_obs), or the workflow's supervisor."""
    spec = results.sweep.settings[task].dataset.supervisor
    if spec:
        from opal_pipeline.data.supervisors import load_supervisor

        return load_supervisor(spec, Path.cwd(), 4, 2).score
    return get_task(task).gt_score


def _first_seed(results: SweepResults, task: str, method: str, stage: str) -> CellResult | None:
    cells = [c for c in results.select(task=task, method=method, last_round=True) if c.artifacts.get(stage)]
    return min(cells, key=lambda c: (c.experiment.seed, c.experiment.algorithm)) if cells else None


def _panel(fig, ax, image: np.ndarray, maze: MazeSpec, title: str, goal: bool) -> None:
    finite = image[np.isfinite(image)]
    low, high = np.percentile(finite, [2, 98]) if finite.size else (0.0, 1.0)
    im = ax.imshow(image, extent=extent(maze), cmap="viridis", interpolation="nearest", zorder=1,
                   vmin=low, vmax=high if high > low else low + 1e-9)
    draw_maze(ax, maze, goal)
    ax.set_title(title, fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)


def heat_maps(results: SweepResults, task: str, maze: MazeSpec, out: Path, data: DataCache) -> list[Item]:
    title = f"{task}: learned reward vs ground truth"
    section = "reward heat maps"
    states, free = grid_states(maze)
    score = gt_score(results, task)
    gt_grid = None
    if score is not None:
        zeros = np.zeros((len(states), 2), dtype=np.float32)
        gt_grid = np.asarray(score(states, zeros, states), dtype=np.float64).reshape(free.shape)
    at_rest = gt_grid is None or np.nanstd(gt_grid[free]) > 1e-9
    panels: list[tuple[str, np.ndarray]] = []
    notes = []
    dataset = next((data.get(c) for c in results.select(task=task) if c.artifacts.get("dataset")), None)
    if at_rest:
        if gt_grid is not None:
            panels.append(("ground truth", np.where(free, gt_grid, np.nan)))
    elif dataset is not None:
        xy = dataset.next_observations[:, :2]
        panels.append(("ground truth", binned_mean(maze, xy, dataset.gt_rewards)))
    learned = 0
    for method in results.sweep.methods:
        cell = _first_seed(results, task, method, "reward")
        if cell is None or (not at_rest and data.get(cell) is None):
            notes.append(f"{method}: reward model missing")
            continue
        model = load_reward_model(cell.artifacts["reward"].path)
        with torch.no_grad():
            if at_rest:
                values = model.mean_reward(torch.from_numpy(states)).double().numpy().reshape(free.shape)
                image = np.where(free, values, np.nan)
            else:
                d = data.get(cell)
                values = model.mean_reward(torch.from_numpy(d.next_observations)).double().numpy()
                image = binned_mean(maze, d.next_observations[:, :2], values)
        panels.append((f"{method}\n(seed {cell.experiment.seed}, {cell.rounds} rounds)", image))
        learned += 1
    if not learned:
        return [Item(section, title, note="; ".join(notes) or "no reward model in the store")]
    fig = new_figure(3.6 * len(panels), 3.4 if maze.shape[0] <= maze.shape[1] else 4.2)
    goal = get_task(task).view.goal
    for i, (name, image) in enumerate(panels):
        _panel(fig, fig.add_subplot(1, len(panels), i + 1), image, maze, name, goal)
    fig.suptitle(title + ("\nat rest (zero velocity)" if at_rest else
                          "\nmean over the dataset's states in 0.2 m bins (the ground truth scores motion)"),
                 fontsize=10)
    return [Item(section, title, save(fig, out / f"{slug('reward_heatmap', task)}.png"),
                 note="; ".join(notes))]


def query_paths(results: SweepResults, task: str, maze: MazeSpec, out: Path, data: DataCache) -> list[Item]:
    items = []
    section = "chosen queries"
    goal = get_task(task).view.goal
    for method in results.sweep.methods:
        title = f"{task} / {method}: active queries (preferred blue, other red)"
        cell = _first_seed(results, task, method, "reward")
        dataset = data.get(cell) if cell is not None else None
        if cell is None or dataset is None:
            items.append(Item(section, title, note="reward model missing"))
            continue
        table = pq.read_table(cell.artifacts["reward"].file(LABELS_FILE)).to_pydict()
        rows = [dict(zip(table, values)) for values in zip(*table.values())]
        active = [r for r in rows if r["round"] >= 1] or rows
        shown = active[:MAX_QUERIES]
        length = cell.experiment.settings.queries.snippet_length
        cols = min(5, len(shown))
        n_rows = math.ceil(len(shown) / cols)
        fig = new_figure(2.6 * cols, 2.4 * n_rows * maze.shape[0] / maze.shape[1] + 0.6)
        states = dataset.next_observations
        for i, r in enumerate(shown):
            ax = fig.add_subplot(n_rows, cols, i + 1)
            draw_maze(ax, maze, goal)
            label = r["label"]
            for start, preferred in ((r["left_start"], label < 0.5), (r["right_start"], label > 0.5)):
                xy = states[start:start + length, :2]
                tie = label == 0.5
                c = "tab:gray" if tie else ("tab:blue" if preferred else "tab:red")
                ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=2, zorder=3)
                ax.plot(xy[0, 0], xy[0, 1], "o", color=c, ms=3, zorder=4)
                ax.annotate("", xy[-1], xy[-2] if len(xy) > 1 else xy[-1],
                            arrowprops={"arrowstyle": "-|>", "color": c, "lw": 1.5}, zorder=4)
            ax.set_title(f"round {r['round']}", fontsize=8)
        fig.suptitle(f"{title}, seed {cell.experiment.seed}" +
                     (f"; first {MAX_QUERIES} of {len(active)}" if len(active) > MAX_QUERIES else ""), fontsize=10)
        items.append(Item(section, title, save(fig, out / f"{slug('queries', task, method)}.png")))
    return items


def rollout_paths(results: SweepResults, task: str, maze: MazeSpec, out: Path) -> list[Item]:
    section = "policy rollouts"
    title = f"{task}: policy rollouts from random starts (o start, x end)"
    spec = get_task(task)
    panels = []
    notes = []
    env = spec.make_env(None)
    try:
        for method in results.columns:
            cell = best_cell(results.select(task=task, method=method, last_round=True))
            if cell is None:
                notes.append(f"{method}: policy missing")
                continue
            e = cell.experiment.settings.evaluation
            paths = rollouts(env, policy_of(cell).act, ROLLOUT_EPISODES, e.seed, e.max_steps or spec.episode_steps)
            panels.append((method, cell, paths))
    finally:
        env.close()
    if not panels:
        return [Item(section, title, note="; ".join(notes))]
    fig = new_figure(3.0 * len(panels), 3.2 if maze.shape[0] <= maze.shape[1] else 3.8)
    for i, (method, cell, paths) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        draw_maze(ax, maze, goal=spec.view.goal)
        for k, path in enumerate(paths):
            c = f"C{k % 10}"
            ax.plot(path.observations[:, 0], path.observations[:, 1], "-", color=c, lw=1.2, alpha=0.85, zorder=3)
            ax.plot(*path.observations[0, :2], "o", color=c, ms=5, mec="black", zorder=4)
            ax.plot(*path.observations[-1, :2], "x", color=c, ms=7, mew=2, zorder=4)
        mean_return = np.mean([p.ret for p in paths])
        ax.set_title(f"{method} (seed {cell.experiment.seed})\nreturn {mean_return:.1f}", fontsize=9,
                     color=colour(method, results.sweep.methods))
    fig.suptitle(title, fontsize=10)
    return [Item(section, title, save(fig, out / f"{slug('rollouts', task)}.png"), note="; ".join(notes))]


def maze_figures(results: SweepResults, out: Path) -> list[Item]:
    items: list[Item] = []
    data = DataCache()
    for task in dict.fromkeys(c.experiment.task for c in results.cells):
        maze = maze_of(results.sweep.task_ref(task))  # an inline task is no maze
        if maze is None:
            continue
        items += heat_maps(results, task, maze, out, data)
        items += query_paths(results, task, maze, out, data)
        items += rollout_paths(results, task, maze, out)
    return items
