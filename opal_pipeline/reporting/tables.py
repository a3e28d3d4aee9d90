"""The paper's tables from collected results, each written as Markdown, CSV and HTML.

- Table 2: task x method, normalized score (GT-reward offline RL = 100, random policy = 0),
  mean ± std over seeds, the best query method per row in bold.
- Table 1: raw returns with the GT, avg, zero rewards and the random policy, degradation %.
- Held-out preference accuracy after 5 and 10 rounds (the paper's appendix), or after the
  rounds that exist when a sweep ran fewer.
A cell the store does not hold is written `missing`; `(k/n)` says only k of n seeds finished.
"""

from __future__ import annotations

import csv
import html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from opal_pipeline.evaluation.summary import DEGRADATION_HEADER, degradation_rows
from opal_pipeline.reporting.collect import BASELINES, SweepResults

ACCURACY_ROUNDS = (5, 10)
"""The rounds after which the paper's appendix reports held-out accuracy."""


@dataclass
class Table:
    """A table to show (header, rows of text, bold cells) and its CSV form (numbers)."""

    name: str  # file stem
    title: str
    header: list[str]
    rows: list[list[str]]
    bold: set[tuple[int, int]] = field(default_factory=set)  # (row, column) of rows
    csv_header: list[str] | None = None
    csv_rows: list[list[object]] | None = None
    note: str = ""

    def markdown(self) -> str:
        lines = ["| " + " | ".join(self.header) + " |", "|" + "|".join("---" for _ in self.header) + "|"]
        for i, row in enumerate(self.rows):
            cells = [f"**{text}**" if (i, j) in self.bold else text for j, text in enumerate(row)]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def csv(self) -> str:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(self.csv_header or self.header)
        for row in self.csv_rows if self.csv_rows is not None else self.rows:
            writer.writerow(["" if isinstance(v, float) and not math.isfinite(v) else v for v in row])
        return buffer.getvalue()

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.header)
        body = []
        for i, row in enumerate(self.rows):
            cells = []
            for j, text in enumerate(row):
                inner = html.escape(text)
                if (i, j) in self.bold:
                    inner = f"<strong>{inner}</strong>"
                cls = ' class="missing"' if text.startswith("missing") else ""
                cells.append(f"<td{cls}>{inner}</td>")
            body.append("<tr>" + "".join(cells) + "</tr>")
        return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n" + "\n".join(body) + "\n</tbody>\n</table>"

    def write(self, folder: Path) -> dict[str, Path]:
        """`name`.md, `name`.csv and `name`.html in `folder`; returns format -> path."""
        paths = {"md": folder / f"{self.name}.md", "csv": folder / f"{self.name}.csv",
                 "html": folder / f"{self.name}.html"}
        note = f"\n{self.note}\n" if self.note else ""
        paths["md"].write_text(f"{self.title}\n\n{self.markdown()}\n{note}")
        paths["csv"].write_text(self.csv())
        title = html.escape(self.title)
        paths["html"].write_text(f"<!doctype html>\n<meta charset=\"utf-8\">\n<title>{title}</title>\n"
                                 f"{STYLE}\n<p>{html.escape(self.title)}</p>\n{self.html()}\n"
                                 + (f"<p>{html.escape(self.note)}</p>\n" if self.note else ""))
        return paths


STYLE = ("<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
         "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}"
         "td:first-child,th:first-child{text-align:left}td.missing{color:#b00}img{max-width:100%}</style>")


def _stats(values: list[float]) -> tuple[float, float, int]:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return float("nan"), float("nan"), 0
    return float(np.mean(finite)), float(np.std(finite)), len(finite)


def _text(mean: float, std: float, n_ok: int, n_all: int, digits: int = 1) -> str:
    if n_ok == 0:
        return "missing" if n_all else "—"
    partial = f" ({n_ok}/{n_all})" if n_ok < n_all else ""
    return f"{mean:.{digits}f} ± {std:.{digits}f}{partial}"


def _row_keys(results: SweepResults) -> list[tuple[str, str]]:
    return list(dict.fromkeys((c.experiment.task, c.experiment.algorithm) for c in results.cells))


def score_grid(results: SweepResults, value: str = "normalized", name: str = "table2_normalized",
               title: str = "") -> Table:
    """Table 2 layout: rows task (algorithm), a column per method, mean ± std over seeds of
    last-round cells; the best query method (baselines excluded) per row in bold."""
    columns = results.columns
    table = Table(name, title or "Normalized score (GT-reward offline RL = 100, random policy = 0), "
                                 "mean ± std over seeds", ["task (algorithm)", *columns], [],
                  csv_header=["task", "algorithm"] + [f"{c}_{s}" for c in columns for s in ("mean", "std", "n")]
                  + ["best"], csv_rows=[])
    for i, (task, algorithm) in enumerate(_row_keys(results)):
        stats = {}
        for column in columns:
            cells = [c for c in results.select(task=task, method=column, last_round=True)
                     if c.experiment.algorithm == algorithm]
            stats[column] = _stats([getattr(c, value) for c in cells]) + (len(cells),)
        learned = [c for c in columns if c not in BASELINES and math.isfinite(stats[c][0])]
        best = max(learned, key=lambda c: stats[c][0]) if learned else None
        table.rows.append([f"{task} ({algorithm})"] + [_text(*stats[c]) for c in columns])
        if best is not None:
            table.bold.add((i, 1 + columns.index(best)))
        table.csv_rows.append([task, algorithm] + [v for c in columns for v in stats[c][:3]] + [best or ""])
    return table


def table2(results: SweepResults) -> Table:
    return score_grid(results)


def raw_returns(results: SweepResults) -> Table:
    return score_grid(results, "raw_return", "returns_raw",
                      "Raw evaluation return (ground-truth reward), mean ± std over seeds")


def has_table1(results: SweepResults) -> bool:
    baselines = set(results.sweep.baselines)
    return "gt" in baselines and bool({"avg", "zero"} & baselines)


def table1(results: SweepResults, threshold: float = 25.0) -> Table:
    """Table 1 layout: raw returns of GT, avg, zero and the random policy, degradation %;
    tasks suited to reward learning (degradation above `threshold`) in bold, as in the paper."""
    rows = degradation_rows(results.scores, results.random_returns, threshold)
    table = Table("table1_degradation", "Reward sensitivity (Table 1 layout): raw returns, mean over seeds; "
                  f"degradation % = max(GT - max(Avg, Zero, Random), 0) / |GT| x 100, suited above {threshold:g}%",
                  list(DEGRADATION_HEADER), rows)
    table.bold = {(i, 0) for i, row in enumerate(rows) if row[-1] == "suited to reward learning"}
    return table


def accuracy_rounds(last: int) -> list[int]:
    """The rounds to report: 5 and 10 as in the paper, capped at the last round that ran."""
    return sorted({min(r, last) for r in ACCURACY_ROUNDS})


def accuracy_table(results: SweepResults) -> Table:
    """Held-out preference accuracy of each query method after 5 and 10 rounds (or the
    rounds that exist), mean over seeds: the paper's appendix table ("acc@5, acc@10")."""
    methods = list(results.sweep.methods)
    tasks = list(dict.fromkeys(c.experiment.task for c in results.cells))
    wanted = {t: accuracy_rounds(results.sweep.settings[t].reward.rounds) for t in tasks}
    table = Table("heldout_accuracy", "", ["task (rounds)", *methods], [],
                  csv_header=["task", "method", "round", "mean", "std", "n", "n_seeds"], csv_rows=[])
    for task in tasks:
        row = [f"{task} ({', '.join(str(r) for r in wanted[task])})"]
        for method in methods:
            rewards = {c.cell.nodes["reward"]: c for c in results.select(task=task, method=method)
                       if c.experiment.round is None}
            parts = []
            for r in wanted[task]:
                values = []
                for c in rewards.values():
                    points = dict(c.stage_output("reward").series.get("reward/heldout_accuracy", []))
                    values.append(points.get(r, float("nan")))
                mean, std, n = _stats(values)
                parts.append(f"{mean:.3f}" if n else "missing")
                table.csv_rows.append([task, method, r, mean, std, n, len(rewards)])
            row.append(", ".join(parts) if any(p != "missing" for p in parts) else "missing")
        table.rows.append(row)
    rounds = sorted({r for rs in wanted.values() for r in rs})
    table.title = (f"Held-out pairwise preference accuracy after {' and '.join(map(str, rounds))} rounds "
                   "of queries (mean over seeds)")
    return table


def all_tables(results: SweepResults, threshold: float = 25.0) -> list[Table]:
    tables = [table2(results), raw_returns(results)]
    if has_table1(results):
        tables.append(table1(results, threshold))
    if results.sweep.methods:
        tables.append(accuracy_table(results))
    return tables
