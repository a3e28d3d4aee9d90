"""Learning curves against the number of preference rounds (the paper's Figure 4).

- normalized score of offline RL on the reward after N rounds, per query method, mean ± std
  over seeds, with the ground-truth line (100) and the zero/avg baselines; the points are
  the rounds in `reward.policy_rounds` plus the last round;
- held-out preference accuracy after every round, per query method (from the reward stage).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator

from opal_pipeline.reporting.collect import BASELINES, SweepResults
from opal_pipeline.reporting.items import Item, slug
from opal_pipeline.reporting.style import colour, new_figure, save

SECTION = "learning curves"


def _mean_std(values: list[float]) -> tuple[float, float]:
    finite = [v for v in values if math.isfinite(v)]
    return (float(np.mean(finite)), float(np.std(finite))) if finite else (float("nan"), float("nan"))


def score_points(results: SweepResults, task: str, algorithm: str, method: str) -> list[tuple[int, float, float, int]]:
    """[(rounds, mean, std, seeds finished)] of a query method's cells, by rounds."""
    by_round: dict[int, list[float]] = {}
    for c in results.select(task=task, method=method):
        if c.experiment.algorithm == algorithm:
            by_round.setdefault(c.rounds, []).append(c.normalized)
    points = []
    for r in sorted(by_round):
        mean, std = _mean_std(by_round[r])
        n = sum(math.isfinite(v) for v in by_round[r])
        if n:
            points.append((r, mean, std, n))
    return points


def score_curves(results: SweepResults, out: Path) -> list[Item]:
    items = []
    methods = list(results.sweep.methods)
    for task, algorithm in dict.fromkeys((c.experiment.task, c.experiment.algorithm) for c in results.cells):
        title = f"{task} ({algorithm}): normalized score vs preference rounds"
        if not methods:
            continue
        curves = {m: score_points(results, task, algorithm, m) for m in methods}
        if not any(len(p) >= 2 for p in curves.values()):
            rounds = results.sweep.settings[task].reward.policy_rounds
            why = ("no cell trains on an earlier round: set reward.policy_rounds, "
                   "e.g. --set 'reward.policy_rounds=[0,5]'"
                   if not rounds else "fewer than two rounds of any method are evaluated yet")
            items.append(Item(SECTION, title, note=why))
            continue
        fig = new_figure(6.0, 4.0)
        ax = fig.add_subplot()
        for method, points in curves.items():
            if not points:
                continue
            x = np.array([p[0] for p in points])
            mean, std = np.array([p[1] for p in points]), np.array([p[2] for p in points])
            ax.plot(x, mean, "o-", color=colour(method, methods), label=method)
            ax.fill_between(x, mean - std, mean + std, color=colour(method, methods), alpha=0.15)
        for baseline in BASELINES:
            cells = [c for c in results.select(task=task, method=baseline) if c.experiment.algorithm == algorithm]
            mean = _mean_std([c.normalized for c in cells])[0]
            if math.isfinite(mean):
                label = "ground-truth reward" if baseline == "gt" else f"{baseline} reward"
                ax.axhline(mean, color=colour(baseline, methods), ls="--" if baseline == "gt" else ":", lw=1.2,
                           label=label)
        _finish_axes(ax, "preference rounds (queries after the initial pairs)",
                     "normalized score (GT = 100, random = 0)", title)
        items.append(Item(SECTION, title, save(fig, out / f"{slug('curve_score', task, algorithm)}.png")))
    return items


def _finish_axes(ax, xlabel: str, ylabel: str, title: str) -> None:
    """Integer round ticks, labels, title, grid and legend: the look every curve shares."""
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def accuracy_curves(results: SweepResults, out: Path) -> list[Item]:
    items = []
    methods = list(results.sweep.methods)
    for task in dict.fromkeys(c.experiment.task for c in results.cells):
        title = f"{task}: held-out preference accuracy vs rounds"
        fig = new_figure(6.0, 4.0)
        ax = fig.add_subplot()
        drawn = False
        for method in methods:
            rewards = {c.cell.nodes["reward"]: c for c in results.select(task=task, method=method)
                       if c.artifacts.get("reward") is not None}
            series = [dict(c.stage_output("reward").series.get("reward/heldout_accuracy", []))
                      for c in rewards.values()]
            steps = sorted({s for points in series for s in points})
            if not steps:
                continue
            values = np.array([[points.get(s, np.nan) for s in steps] for points in series])
            mean, std = np.nanmean(values, 0), np.nanstd(values, 0)
            seeds = f"{len(series)} seed" + ("s" if len(series) != 1 else "")
            ax.plot(steps, mean, "o-", ms=3, color=colour(method, methods), label=f"{method} ({seeds})")
            ax.fill_between(steps, mean - std, mean + std, color=colour(method, methods), alpha=0.15)
            drawn = True
        if not drawn:
            items.append(Item(SECTION, title, note="no reward model of this task is in the store yet"))
            continue
        ax.axhline(0.5, color="tab:gray", ls=":", lw=1, label="chance")
        _finish_axes(ax, "preference rounds", "held-out pairwise accuracy", title)
        items.append(Item(SECTION, title, save(fig, out / f"{slug('curve_accuracy', task)}.png")))
    return items
