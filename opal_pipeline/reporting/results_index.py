"""`docs/results/`: every results table and curve, rebuilt from the committed rows.

Layout written by `build_results`:

    <out>/index.md                 the tables, which parts are done, how each was made
    <out>/tables/<name>.{md,csv,html}
    <out>/figures/label_efficiency_<task>.png

Each part's provenance (command, wall time, compute time, CPU, commit) is the sidecar
`<data>/<part>.meta.json` that `opal-pipe results export` writes next to its rows.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from opal_pipeline.reporting.results_data import ResultRow, ResultsDataError, read_all, unique_cells
from opal_pipeline.reporting.deviation_tables import deviation_tables
from opal_pipeline.reporting.results_tables import (
    QUERY_METHODS,
    Interval,
    convergence,
    slug,
    label_efficiency,
    normalized_scores,
    table1,
    table2,
    table2_raw_returns,
    table3,
)
from opal_pipeline.reporting.style import colour, new_figure, save
from opal_pipeline.reporting.tables import Table


@dataclass
class ResultsBuild:
    out: Path
    tables: list[Table] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    parts: list[dict] = field(default_factory=list)
    duplicates: list[ResultRow] = field(default_factory=list)  # rows of a cell and seed read earlier
    superseded: dict[str, str] = field(default_factory=dict)  # part -> why its rows are left out


def read_meta(data: Path) -> list[dict]:
    """Every part's provenance sidecar, in part-name order."""
    metas = []
    for path in sorted(data.glob("*.meta.json")):
        try:
            metas.append(json.loads(path.read_text()))
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    return metas


def superseded_parts(parts: list[dict]) -> dict[str, str]:
    """{part: why} for each part whose ``behaviour_data`` (the content tag of every D4RL-level
    task it used, recorded at export) differs from the levels shipped now: its data came from
    a behaviour policy since replaced, so its rows no longer describe the task of that name."""
    from opal_pipeline.data.behaviour_library import data_tags

    out = {}
    for meta in parts:
        recorded = meta.get("behaviour_data") or {}
        current = data_tags(recorded)
        changed = [f"{task} {recorded[task]} -> {current[task]}" for task in sorted(recorded)
                   if current.get(task) != recorded[task]]
        if changed:
            out[meta["part"]] = "made from behaviour levels since replaced (" + ", ".join(changed) + ")"
    return out


def best_active(curves: dict[str, list[tuple[int, Interval]]]) -> str | None:
    """The active method with the highest mean score at its largest label count, of those
    with a curve (points at two label counts or more) when any has one: an end point alone is
    not a curve to set beside random's."""
    active = {m: points for m, points in curves.items() if m != "random" and points
              and math.isfinite(points[-1][1].mean)}
    with_curve = {m: points for m, points in active.items() if len(points) > 1} or active
    return max(with_curve, key=lambda m: with_curve[m][-1][1].mean) if with_curve else None


def efficiency_figure(task: str, label: str, curves: dict[str, list[tuple[int, Interval]]], path: Path) -> Path:
    """Normalized score vs labels with 95% bands, random against the best active method."""
    fig = new_figure(5.5, 3.6)
    ax = fig.add_subplot()
    shown = [m for m in ("random", best_active(curves)) if m in curves]
    for method in shown:
        points = [(x, i) for x, i in curves[method] if i.n]
        xs = [x for x, _ in points]
        ax.plot(xs, [i.mean for _, i in points], marker="o", label=method, color=colour(method, QUERY_METHODS))
        ax.fill_between(xs, [i.low for _, i in points], [i.high for _, i in points], alpha=0.2,
                        color=colour(method, QUERY_METHODS))
    ax.axhline(100.0, color="black", linewidth=0.8, linestyle="--", label="GT reward")
    ax.set_xlabel("preference labels")
    ax.set_ylabel("normalized score")
    ax.set_title(f"{task}: label efficiency\n{label}", fontsize=9)
    ax.legend(fontsize=8)
    return save(fig, path)


def _parts_section(parts: list[dict], rows: list[ResultRow], superseded: dict[str, str]) -> list[str]:
    counts: dict[str, int | str] = {}
    for r in rows:
        counts[r.part] = counts.get(r.part, 0) + 1
    for part in superseded:
        counts[part] = "0 (left out)"
    lines = ["## Parts (what has been run)", "",
             "| part | status | cells | command | wall time | stage compute time | CPU | commit |",
             "|---|---|---|---|---|---|---|---|"]
    for meta in parts:
        wall = meta.get("wall_time_s")
        status = f"superseded: {superseded[meta['part']]}" if meta["part"] in superseded else meta.get("status", "?")
        lines.append(f"| {meta['part']} | {status} | {counts.get(meta['part'], 0)} | "
                     f"`{meta.get('command', '?')}` | {_duration(wall)} | {_duration(meta.get('compute_time_s'))} | "
                     f"{meta.get('cpu', '?')} | {meta.get('commit', '?')[:12]} |")
    return lines + [""]


PLAN_FILE = "plan.csv"
"""<out>/plan.csv: the rows the results should hold (issue 16), each with why it is missing
when no part has it: table (1, 2, 3 or curve: cells trained on an earlier round), task,
algorithm, protocol, dataset_steps, rl_updates, replay_buffer ('' = all data; '*' in any
of these = any value), why_missing."""
ANALYSIS_FOLDER = "analysis"
"""Written analyses beside the index (Markdown, linked from it)."""


def _plan_section(plan_path: Path, rows: list[ResultRow]) -> list[str]:
    """Each planned row, done (with its seeds and parts) or not run (and why), from the rows."""
    if not plan_path.is_file():
        return []
    columns = ("table", "task", "algorithm", "protocol", "dataset_steps", "rl_updates", "replay_buffer", "why_missing")
    with plan_path.open(newline="") as handle:
        plan = list(csv.DictReader(handle))
    for line, item in enumerate(plan, start=2):
        missing = [c for c in columns if item.get(c) is None]
        if missing or None in item:
            raise ResultsDataError(f"{plan_path}:{line}: expected the {len(columns)} fields {', '.join(columns)}; "
                                   + (f"'{missing[0]}' is missing" if missing else "the line has extra fields "
                                      "(quote a why_missing that holds a comma)"))
    lines = ["## Rows planned and done", "", f"From `{plan_path.name}`; a row is done when a part holds its cells "
             "at its scale.", "", "| table | task | algorithm | scale | status |", "|---|---|---|---|---|"]
    for item in plan:
        match = [r for r in rows if all(item[name] in ("*", str(getattr(r, name))) for name in
                                        ("task", "algorithm", "protocol", "dataset_steps", "rl_updates", "replay_buffer"))
                 and bool(r.round) == (item["table"] == "curve")]  # Tables 1-3 read last-round cells
        if item["table"] == "curve":
            match = [r for r in match if math.isfinite(r.raw_return)]
        elif item["table"] == "3":
            match = [r for r in match if math.isfinite(r.heldout_accuracy_10)]
        elif item["table"] == "1":
            match = [r for r in match if r.method in ("gt", "avg", "zero") and math.isfinite(r.raw_return)]
        else:
            match = [r for r in match if r.method in QUERY_METHODS and math.isfinite(r.raw_return)]
        status = _plan_status(match, PLAN_COLUMNS.get(item["table"], ()), item["why_missing"])
        buffer = (f"last {int(item['replay_buffer']):,}" if item["replay_buffer"].isdigit()
                  else {"": "all data", "*": "any buffer"}.get(item["replay_buffer"], item["replay_buffer"]))
        steps = f"{int(item['dataset_steps']):,}" if item["dataset_steps"].isdigit() else "any number of"
        updates = f"{int(item['rl_updates']):,}" if item["rl_updates"].isdigit() else "any"
        scale = f"{item['protocol']}, {steps} transitions, {updates} RL updates, {buffer}"
        lines.append(f"| {item['table']} | {item['task']} | {item['algorithm']} | {scale} | {status} |")
    return lines + [""]


PLAN_COLUMNS = {"1": ("gt", "avg", "zero"), "2": QUERY_METHODS, "3": QUERY_METHODS}
"""The columns a plan row of each table needs before it counts as done (a curve needs none)."""


def _plan_status(match: list[ResultRow], columns: tuple[str, ...], why_missing: str) -> str:
    """"done: N seeds (parts)" when every column has cells on as many seeds as the best-seeded
    one, "partly done: ..." naming the columns not run yet or short of seeds (then the plan's
    note), or "not run: why"."""
    if not match:
        return f"not run: {why_missing}"
    parts = ", ".join(sorted({r.part for r in match}))
    seeds = {column: {r.seed for r in match if r.method == column} for column in columns}
    most = max((len(found) for found in seeds.values()), default=len({r.seed for r in match}))
    absent = [column for column, found in seeds.items() if not found]
    short = [f"{column} ({len(found)} of {most})" for column, found in seeds.items() if 0 < len(found) < most]
    if absent or short:
        gaps = ([f"not run yet: {', '.join(absent)}"] if absent else []) + (
            [f"fewer seeds: {', '.join(short)}"] if short else [])
        plan_note = f". {why_missing}" if why_missing else ""  # what the rest costs, where the plan says
        return f"partly done: {_seed_count(most)} ({parts}); {'; '.join(gaps)}{plan_note}"
    return f"done: {_seed_count(most)} ({parts})"


def _seed_count(n: int) -> str:
    return f"{n} seed" + ("" if n == 1 else "s")


def _duration(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "not recorded"
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.2f} h"


def build_results(data: Path | str, out: Path | str, threshold: float = 25.0) -> ResultsBuild:
    """Every table and figure from the rows under `data`, written under `out`."""
    data, out = Path(data), Path(out)
    parts = read_meta(data)
    superseded = superseded_parts(parts)
    current = [r for r in read_all(data) if r.part not in superseded]
    rows, dropped = unique_cells(current)
    build = ResultsBuild(out, parts=parts, duplicates=dropped, superseded=superseded)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    at_protocol = [r for r in rows if not r.deviation]  # deviation rows: their own tables, beside the protocol's
    normalized_and_raw = zip(table2(at_protocol), table2_raw_returns(at_protocol), strict=True)  # one per Table 2
    build.tables = [*(table for pair in normalized_and_raw for table in pair), *table1(at_protocol, threshold)]
    accuracy = table3(at_protocol)
    if accuracy is not None:
        build.tables.append(accuracy)
    build.tables += convergence([r for r in current if not r.deviation])  # it reports repeats on other CPUs
    build.tables += deviation_tables(rows)
    names = [table.name for table in build.tables]
    clashes = sorted({name for name in names if names.count(name) > 1})
    if clashes:  # one file would overwrite another
        raise ValueError(f"two results tables would be written as {clashes[0]}.md: their variants' names need more "
                         "than their first characters to tell them apart")
    stale = [*(p for p in (out / "tables").iterdir() if p.suffix in {".md", ".csv", ".html"}),
             *(out / "figures").glob("label_efficiency_*.png")]
    for path in stale:  # a table or curve no row makes any more (its part superseded) goes; the rest are rewritten
        path.unlink()
    for table in build.tables:
        table.write(out / "tables")
    for (variant, task, algorithm), curves in label_efficiency(at_protocol).items():
        name = f"label_efficiency_{task}_{algorithm}_{slug(variant)}.png"
        seeds = ", ".join(str(s) for s in curves.seeds)
        build.figures.append(efficiency_figure(task, f"{algorithm.upper()}, {variant}; seeds {seeds}",
                                               curves.by_method, out / "figures" / name))
    (out / "index.md").write_text(index_markdown(build, rows))
    return build


def index_markdown(build: ResultsBuild, rows: list[ResultRow]) -> str:
    normalized = normalized_scores(rows)
    n_scored = sum(1 for v in normalized.values() if math.isfinite(v))
    lines = ["# opal-pipe results", "",
             "Generated by `opal-pipe results build` from the per-cell rows under `data/` (one CSV per part, "
             "each row with its cell, seed, stage keys, commit and CPU). Nothing here is typed by hand; the "
             "paper's values (`opal_pipeline/reporting/paper_values.csv`, with the .tex line of each) stand "
             "beside ours. `(outside CI)` marks a paper value outside our 95% bootstrap interval.", "",
             f"{len(rows)} cells in {len(build.parts)} parts; {n_scored} with a normalized score.", ""]
    lines += _parts_section(build.parts, rows, build.superseded)
    lines += _plan_section(build.out / PLAN_FILE, [r for r in rows if not r.deviation])
    lines += _duplicates_section(build.duplicates)
    for table in build.tables:
        lines += [f"## {table.title}", "", table.markdown(), ""]
        if table.note:
            lines += [table.note, ""]
    if build.figures:
        lines += ["## Label efficiency", ""]
        lines += [f"![{p.stem}](figures/{p.name})" for p in build.figures] + [""]
    lines += _analysis_section(build.out / ANALYSIS_FOLDER)
    return "\n".join(lines)


def _duplicates_section(duplicates: list[ResultRow]) -> list[str]:
    """One line per part and cell whose seeds an earlier part already gave (a part that reuses
    cached GT policies, say), its seeds as ranges: `table2-hopper-a: hopper-random/gt, seeds 0-4`."""
    if not duplicates:
        return []
    seeds: dict[tuple[str, str, str], set[int]] = {}
    for row in duplicates:
        seeds.setdefault((row.part, row.task, row.method), set()).add(row.seed)
    lines = [f"{len(duplicates)} rows repeat a cell and seed already read from an earlier part and are left "
             "out of the tables:", ""]
    lines += [f"- {part}: {task}/{method}, {seed_ranges(found)}"
              for (part, task, method), found in sorted(seeds.items())]
    return lines + [""]


def seed_ranges(seeds: set[int]) -> str:
    """`{0, 1, 2, 4}` -> "seeds 0-2, 4"; `{3}` -> "seed 3"."""
    ordered = sorted(seeds)
    runs: list[list[int]] = []
    for seed in ordered:
        if runs and seed == runs[-1][-1] + 1:
            runs[-1].append(seed)
        else:
            runs.append([seed])
    text = ", ".join(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]) for run in runs)
    return f"{'seed' if len(ordered) == 1 else 'seeds'} {text}"


def _analysis_section(folder: Path) -> list[str]:
    """Links to the written analyses (`analysis/*.md`: experiments that explain a difference
    from the paper), each by its first heading."""
    pages = sorted(folder.glob("*.md")) if folder.is_dir() else []
    if not pages:
        return []
    lines = ["## Analyses (experiments that explain a difference from the paper)", ""]
    for page in pages:
        heading = next((line.lstrip("# ").strip() for line in page.read_text().splitlines() if line.startswith("#")),
                       page.stem)
        lines.append(f"- [{heading}]({ANALYSIS_FOLDER}/{page.name})")
    return lines + [""]
