"""The paper's tables rebuilt from committed per-cell rows (``results_data``), the paper's
value beside every cell.

- Table 2: normalized score per (variant, algorithm, task) and query method, mean with a 95%
  bootstrap confidence interval over seeds; GT-reward offline RL of the same (task, algorithm,
  variant) = 100, random policy = 0. Beside it the same cells' raw returns.
- Table 1: raw returns with the GT, Avg and Zero rewards and the random policy, degradation %
  and the verdict at the threshold (25% in the paper).
- Table 3: held-out pairwise accuracy after 5 and 10 rounds.
- Label efficiency: normalized score against the number of labels, for the cells that trained
  on an earlier round's reward.
Each cell says plainly where it falls outside the paper's value: `paper X (outside CI)`.
"""

from __future__ import annotations

import csv
import hashlib
import math
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from opal_pipeline.evaluation.rollouts import normalized_score
from opal_pipeline.reporting.results_data import ResultRow, is_linear_paper_head
from opal_pipeline.reporting.tables import Table

PAPER_VALUES = Path(__file__).with_name("paper_values.csv")
QUERY_METHODS = ("random", "ensemble-disagreement", "ensemble-infogain", "dropout-disagreement", "dropout-infogain")
BOOTSTRAP_RESAMPLES = 10_000
LINEAR_HEAD = "linear head"
LINEAR_HEAD_NOTE = ("linear head: a protocol-paper dropout reward learned with a linear output layer (every dropout "
                    "cell exported before session 15); the authors' DropoutNet, and protocol paper since, end in a "
                    "ReLU (docs/protocol.md), so these cells are not yet at the paper's protocol.")


def linear_head(cells: list[ResultRow]) -> bool:
    """Whether any of `cells` is a protocol-paper dropout reward with the linear head."""
    return any(is_linear_paper_head(c) for c in cells)


def _head_mark(text: str, cells: list[ResultRow]) -> str:
    return f"{text} · {LINEAR_HEAD}" if linear_head(cells) else text


def _head_note(cells: list[ResultRow]) -> str:
    """The table note that explains `linear head`, when any of `cells` carries the mark."""
    return LINEAR_HEAD_NOTE if linear_head(cells) else ""


@dataclass(frozen=True)
class Interval:
    """Mean of `n` values and its bootstrap confidence interval [low, high]."""

    mean: float
    low: float
    high: float
    n: int

    def text(self, digits: int = 1) -> str:
        if self.n == 0:
            return "missing"
        if self.n == 1:
            return f"{self.mean:.{digits}f} (1 seed)"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"

    def contains(self, value: float) -> bool:
        return self.n > 1 and self.low <= value <= self.high


def bootstrap_interval(values: list[float], level: float = 0.95, seed: int = 0) -> Interval:
    """Percentile bootstrap of the mean over `values` (NaNs dropped), seeded: the same rows
    always give the same interval."""
    finite = np.array([v for v in values if math.isfinite(v)], dtype=np.float64)
    if finite.size == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    mean = float(finite.mean())
    if finite.size == 1:
        return Interval(mean, mean, mean, 1)
    rng = np.random.default_rng(seed)
    means = finite[rng.integers(0, finite.size, size=(BOOTSTRAP_RESAMPLES, finite.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    return Interval(mean, float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail)), int(finite.size))


def paper_values(path: Path = PAPER_VALUES) -> dict[tuple[str, str, str, str], float]:
    """(table, algorithm, task, column) -> the value the paper reports (see its `source` column)."""
    with path.open(newline="") as handle:
        return {(r["table"], r["algorithm"], r["task"], r["column"]): float(r["value"]) for r in csv.DictReader(handle)}


def normalized_scores(rows: list[ResultRow]) -> dict[ResultRow, float]:
    """Each row's normalized score: the GT-reward mean of its (variant, task, algorithm) = 100
    (last-round GT rows at the protocol: a deviation's GT policies are not the normaliser), its
    task's random policy = 0. NaN where no GT row exists."""
    gt: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for r in rows:
        if r.method == "gt" and not r.round and not r.deviation:
            gt[(r.variant, r.task, r.algorithm)].append(r.raw_return)
    out = {}
    for r in rows:
        reference = gt.get((r.variant, r.task, r.algorithm))
        out[r] = (normalized_score(r.raw_return, r.random_return, float(np.mean(reference)))
                  if reference and math.isfinite(r.random_return) else float("nan"))
    return out


def _paper_note(interval: Interval, paper: float | None, digits: int) -> str:
    if paper is None:
        return interval.text(digits)
    verdict = "" if interval.n < 2 else " (inside CI)" if interval.contains(paper) else " (outside CI)"
    return f"{interval.text(digits)} · paper {paper:.{digits}f}{verdict}"


def group_rows(rows: list[ResultRow], *fields: str) -> dict[tuple, list[ResultRow]]:
    groups: dict[tuple, list[ResultRow]] = defaultdict(list)
    for r in rows:
        groups[tuple(getattr(r, f) for f in fields)].append(r)
    return dict(sorted(groups.items()))


def _seeds(rows: list[ResultRow]) -> str:
    counts = sorted({n for n in _count_by(rows, "method").values()})
    return "/".join(str(n) for n in counts) or "0"


def _count_by(rows: list[ResultRow], field: str) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for r in rows:
        counts[getattr(r, field)] += 1
    return counts


@dataclass(frozen=True)
class Table2Group:
    """The cells of one Table 2: its (variant, algorithm), the query methods that have cells, and
    per task (sorted) the last-round cells with a normalized score, baselines included."""

    variant: str
    algorithm: str
    methods: list[str]
    tasks: list[tuple[str, list[ResultRow]]]


def table2_groups(rows: list[ResultRow], scores: dict[ResultRow, float]) -> list[Table2Group]:
    """One group per (variant, algorithm) with query-method cells. A task with baselines only
    (a Table 1 part) is left out unless the paper's Table 2 has its row."""
    paper = paper_values()
    last = [r for r in rows if not r.round and math.isfinite(scores[r])]  # reward-only rows: Table 3 alone
    groups = []
    for (variant, algorithm), group in group_rows(last, "variant", "algorithm").items():
        methods = [m for m in QUERY_METHODS if any(r.method == m for r in group)]
        if not methods:
            continue
        tasks = []
        for (task,), cells in group_rows(group, "task").items():
            in_paper = any(("table2", algorithm, task, method) in paper for method in methods)
            if in_paper or any(c.method in methods for c in cells):
                tasks.append((task, cells))
        groups.append(Table2Group(variant, algorithm, methods, tasks))
    return groups


def table2(rows: list[ResultRow]) -> list[Table]:
    """One Table 2 per (variant, algorithm): task rows, query-method columns, normalized."""
    scores = normalized_scores(rows)
    paper = paper_values()
    tables = []
    for group in table2_groups(rows, scores):
        algorithm, methods = group.algorithm, group.methods
        table = Table(f"table2_{algorithm}_{slug(group.variant)}", f"Table 2 ({algorithm.upper()}), {group.variant}: "
                      "normalized score (GT reward = 100, random policy = 0), mean [95% bootstrap CI] over seeds",
                      ["task", "seeds", *methods], [], csv_header=["task", "method", "mean", "low", "high", "n",
                                                               "paper"], csv_rows=[])
        for task, cells in group.tasks:
            row = [task, _seeds([c for c in cells if c.method in methods])]
            for method in methods:
                of_method = [c for c in cells if c.method == method]
                interval = bootstrap_interval([scores[c] for c in of_method])
                value = paper.get(("table2", algorithm, task, method))
                row.append(_head_mark(_paper_note(interval, value, 1), of_method))
                table.csv_rows.append([task, method, interval.mean, interval.low, interval.high, interval.n,
                                       "" if value is None else value])
            table.rows.append(row)
        table.note = _head_note([c for _, cells in group.tasks for c in cells])
        tables.append(table)
    return tables


def table2_raw_returns(rows: list[ResultRow]) -> list[Table]:
    """Each Table 2's raw returns: per task, the GT-reward policies (the normaliser's 100), the
    random policy (its 0) and every query method, mean [95% bootstrap CI] over seeds of each
    seed's evaluation return. The paper gives no raw Table 2 values, so none stand beside."""
    scores = normalized_scores(rows)
    tables = []
    for group in table2_groups(rows, scores):
        algorithm, methods = group.algorithm, group.methods
        table = Table(f"table2raw_{algorithm}_{slug(group.variant)}", f"Table 2 ({algorithm.upper()}), "
                      f"{group.variant}: raw returns, mean [95% bootstrap CI] over seeds; GT and the random policy "
                      "are the normalized table's 100 and 0",
                      ["task", "seeds", "GT", "random policy", *methods], [],
                      csv_header=["task", "method", "mean", "low", "high", "n"], csv_rows=[])
        for task, cells in group.tasks:
            row = [task, _seeds([c for c in cells if c.method in methods])]
            random_return = cells[0].random_return  # one number per task, not a mean over seeds
            gt, *learned = [bootstrap_interval([c.raw_return for c in cells if c.method == m]) for m in ("gt", *methods)]
            row += [gt.text(1), f"{random_return:.1f}",
                    *(_head_mark(i.text(1), [c for c in cells if c.method == m]) for m, i in zip(methods, learned))]
            table.csv_rows.append([task, "gt", gt.mean, gt.low, gt.high, gt.n])
            table.csv_rows.append([task, "random policy", random_return, random_return, random_return, 1])
            table.csv_rows += [[task, m, i.mean, i.low, i.high, i.n] for m, i in zip(methods, learned, strict=True)]
            table.rows.append(row)
        table.note = _head_note([c for _, cells in group.tasks for c in cells])
        tables.append(table)
    return tables


def table1(rows: list[ResultRow], threshold: float = 25.0) -> list[Table]:
    """One Table 1 per (variant, algorithm) with Avg or Zero cells: raw returns of GT, Avg, Zero
    and the random policy, degradation % = max(GT - max(Avg, Zero, Random), 0) / |GT| x 100,
    verdict at `threshold`. GT cells alone (a convergence check's) make no Table 1."""
    paper = paper_values()
    last = [r for r in rows if not r.round and r.method in ("gt", "avg", "zero")]
    tables = []
    for (variant, algorithm), group in group_rows(last, "variant", "algorithm").items():
        if all(r.method == "gt" for r in group):
            continue
        table = Table(f"table1_{algorithm}_{slug(variant)}", f"Table 1 ({algorithm.upper()}), {variant}: raw "
                      "returns, mean [95% bootstrap CI] over seeds; paper value beside each",
                      ["task", "seeds", "GT", "Avg", "Zero", "Random policy", "Degradation %",
                       f"verdict at {threshold:g}%"], [])
        for (task,), cells in group_rows(group, "task").items():
            means = {}
            row = [task, _seeds(cells)]
            for column in ("gt", "avg", "zero"):
                interval = bootstrap_interval([c.raw_return for c in cells if c.method == column])
                means[column] = interval.mean
                row.append(_paper_note(interval, paper.get(("table1", algorithm, task, column)), 1))
            random_return = cells[0].random_return
            row.append(_paper_note(Interval(random_return, random_return, random_return, 1),
                                   paper.get(("table1", algorithm, task, "random")), 1).replace(" (1 seed)", ""))
            degradation = _degradation(means["gt"], means["avg"], means["zero"], random_return)
            paper_deg = paper.get(("table1", algorithm, task, "degradation"))
            ours = f"{degradation:.1f}" if math.isfinite(degradation) else "missing"
            row.append(ours + ("" if paper_deg is None else f" · paper {paper_deg:.1f}"))
            row.append(_verdict(degradation, paper_deg, threshold))
            table.rows.append(row)
        tables.append(table)
    return tables


def convergence(rows: list[ResultRow]) -> list[Table]:
    """The convergence checks: GT-reward raw return against RL updates, one table per
    (algorithm, task, protocol, transitions, buffer) whose GT cells ran at two or more update
    counts; a row per count with each seed's return, the mean [95% bootstrap CI], the random
    policy's return and the CPU of its points. A scale short of the paper's counts only where its
    scores have stopped moving; this is where a reader sees whether they have.

    A check follows each seed's training, and CPUs may round differently, so a seed's point run
    again on another CPU is not dropped unseen: `rows` may repeat a cell and seed (build_results
    passes them before `unique_cells`), the first in part order is shown, and the note says for
    each repeat from another CPU whether it gave the same return to the last digit."""
    gt = [r for r in rows if not r.round and r.method == "gt" and math.isfinite(r.raw_return)]
    tables = []
    for (algorithm, task, protocol, steps, buffer), group in group_rows(
            gt, "algorithm", "task", "protocol", "dataset_steps", "replay_buffer").items():
        by_updates = group_rows(group, "rl_updates")
        if len(by_updates) < 2:
            continue
        seeds = sorted({r.seed for r in group})
        data = f"last {int(buffer):,} transitions" if str(buffer).isdigit() else "all data"
        scale = f"protocol {protocol}, {steps:,} transitions, {data}"
        table = Table(f"convergence_{algorithm}_{slug(task)}_{slug(scale)}",
                      f"Convergence check ({algorithm.upper()}, {task}), {scale}: GT-reward raw return against RL "
                      "updates, each seed, mean [95% bootstrap CI]",
                      ["RL updates", *(f"seed {s}" for s in seeds), "mean [95% CI]", "random policy", "CPU"], [],
                      csv_header=["rl_updates", *(f"seed_{s}" for s in seeds), "mean", "ci_low", "ci_high",
                                  "random_return", "cpu"], csv_rows=[])
        repeats = []
        for (updates,), cells in by_updates.items():
            shown: dict[int, ResultRow] = {}
            for cell in cells:
                first = shown.setdefault(cell.seed, cell)
                if cell.cpu != first.cpu:
                    repeats.append(_repeat_on_another_cpu(first, cell))
            per_seed = {seed: cell.raw_return for seed, cell in shown.items()}
            cpus = "; ".join(sorted({cell.cpu for cell in shown.values()}))
            interval = bootstrap_interval(list(per_seed.values()))
            table.rows.append([f"{updates:,}", *(f"{per_seed[s]:.1f}" if s in per_seed else "" for s in seeds),
                               interval.text(1), f"{cells[0].random_return:.1f}", cpus])
            table.csv_rows.append([updates, *(per_seed.get(s, float("nan")) for s in seeds), interval.mean,
                                   interval.low, interval.high, cells[0].random_return, cpus])
        table.note = " ".join(dict.fromkeys(repeats))
        tables.append(table)
    return tables


def _repeat_on_another_cpu(first: ResultRow, again: ResultRow) -> str:
    """One sentence on a convergence point that ran on two CPUs: the same return, or both."""
    where = (f"Seed {first.seed} at {first.rl_updates:,} updates ran on {first.cpu} ({first.part}) and "
             f"{again.cpu} ({again.part})")
    if first.raw_return == again.raw_return:
        return f"{where}: the same return to the last digit ({first.raw_return!r})."
    return f"{where}: {first.raw_return:.1f} and {again.raw_return:.1f} (the table shows the first)."


def _degradation(gt: float, avg: float, zero: float, random_return: float) -> float:
    """NaN until GT, Avg and Zero all have cells: with one missing, the max is not the paper's."""
    if not all(math.isfinite(v) for v in (gt, avg, zero)) or abs(gt) < 1e-12:
        return float("nan")
    others = [v for v in (avg, zero, random_return) if math.isfinite(v)]
    return max(gt - max(others), 0.0) / abs(gt) * 100.0


def _verdict(degradation: float, paper: float | None, threshold: float) -> str:
    if not math.isfinite(degradation):
        return "missing"
    ours = "suited" if degradation > threshold else "not suited"
    if paper is None:
        return f"{ours} (not in the paper)"
    theirs = "suited" if paper > threshold else "not suited"
    return ours + (" (as the paper)" if ours == theirs else f" (paper: {theirs})")


def table3(rows: list[ResultRow]) -> Table | None:
    """Held-out accuracy after 5 and 10 rounds per task and query method.

    A reward model does not depend on the policies trained on it, so rows are grouped by what
    the reward models were learned from (task, protocol, dataset), not by the policy variant,
    and each (method, seed) counts once: its model with the most labels, which holds both the
    5-round and the 10-round accuracy (a 10-round model's first 5 rounds are the 5-round model).
    Of two models with as many labels, the first read is kept: Table 3 takes the reward models of
    one dataset and protocol as one experiment (a changed reward learner, e.g. a noisy labeler,
    belongs in its own part and report, not here). A method with any reward model at the
    authors' ReLU dropout head drops its linear-head models in that group, so a 10-round
    linear model of one policy variant never stands in for a 5-round ReLU model of another.
    """
    paper = paper_values()
    last = [r for r in rows if not r.round and r.method in QUERY_METHODS]
    if not last:
        return None
    methods = [m for m in QUERY_METHODS if any(r.method == m for r in last)]
    table = Table("table3_heldout_accuracy", "Table 3: held-out pairwise accuracy after 5 / 10 rounds, mean "
                  "[95% bootstrap CI] over seeds (one reward model per seed, the one with the most labels); "
                  "paper value beside", ["reward models", "task", "rounds", *methods], [])
    shown: list[ResultRow] = []
    for (task, protocol, dataset_key), cells in group_rows(last, "task", "protocol", "dataset_key").items():
        with_relu = {c.method for c in cells if c.dropout_output == "relu"}
        longest: dict[tuple[str, int], ResultRow] = {}
        for cell in cells:
            if cell.method in with_relu and is_linear_paper_head(cell):
                continue
            kept = longest.get((cell.method, cell.seed))
            if kept is None or cell.queries > kept.queries:
                longest[(cell.method, cell.seed)] = cell
        shown.extend(longest.values())
        label = f"protocol {protocol}, {cells[0].dataset_steps:,} transitions"
        for column, attribute in ((5, "heldout_accuracy_5"), (10, "heldout_accuracy_10")):
            row = [label, task, str(column)]
            for method in methods:
                models = [c for (m, _), c in sorted(longest.items()) if m == method]
                interval = bootstrap_interval([getattr(c, attribute) for c in models])
                row.append(_head_mark(_paper_note(interval, paper.get(("table3", "any", task, f"{method}@{column}")),
                                                  3), models))
            table.rows.append(row)
    table.note = _head_note(shown)
    return table


@dataclass(frozen=True)
class EfficiencyCurves:
    """One label-efficiency figure: method -> [(labels, normalized interval)], on `seeds` only."""

    by_method: dict[str, list[tuple[int, Interval]]]
    seeds: tuple[int, ...]
    """The seeds every point of every multi-point curve has (a curve compares like with like)."""


def label_efficiency(rows: list[ResultRow]) -> dict[tuple[str, str, str], EfficiencyCurves]:
    """(variant, task, algorithm) -> the curves over every round that trained a policy, for the
    query methods. Points are read on the seeds that every point of every method with more than
    one point has: a point on 5 seeds beside one on 3 would mix seed spread into the slope."""
    scores = normalized_scores(rows)
    curves: dict[tuple[str, str, str], EfficiencyCurves] = {}
    learned = [r for r in rows if r.method in QUERY_METHODS and math.isfinite(scores[r])]
    for key, group in group_rows(learned, "variant", "task", "algorithm").items():
        seeds_at: dict[tuple[str, int], set[int]] = defaultdict(set)
        for r in group:
            seeds_at[(r.method, r.queries)].add(r.seed)
        points_of = Counter(method for method, _ in seeds_at)
        multi = [seeds for (method, _), seeds in seeds_at.items() if points_of[method] > 1]
        common = set.intersection(*multi) if multi else set()
        if not common:
            continue
        by_method: dict[str, list[tuple[int, Interval]]] = {}
        for (method,), cells in group_rows([r for r in group if r.seed in common], "method").items():
            points = [(labels, bootstrap_interval([scores[c] for c in same]))
                      for (labels,), same in group_rows(cells, "queries").items()]
            by_method[method] = sorted(points)
        curves[key] = EfficiencyCurves(by_method, tuple(sorted(common)))
    return curves


SLUG_LENGTH = 60


def slug(text: str) -> str:
    """A file-name stem for `text`: lower-case alphanumerics joined by '-', at most SLUG_LENGTH
    characters; a longer one is cut and ends in 8 hex digits of the whole, so that two texts
    which share their first 51 characters still get two names."""
    keep = "".join(c if c.isalnum() else "-" for c in text.lower())
    whole = "-".join(part for part in keep.split("-") if part)
    if len(whole) <= SLUG_LENGTH:
        return whole
    digest = hashlib.sha1(whole.encode()).hexdigest()[:8]
    return f"{whole[:SLUG_LENGTH - 9].rstrip('-')}-{digest}"
