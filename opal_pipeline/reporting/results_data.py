"""Per-cell results as small committed CSV files: what the results tables are made from.

The store does not outlive a machine, so a finished part of an experiment is exported as rows,
one per cell (task, method, algorithm, seed, round), each with the stage keys behind it, the
commit and the CPU that made it. ``docs/results/data/<part>.csv`` holds one part; exporting a
part again replaces its file whole (atomically), so no row is lost or doubled. The tables of
``results_tables`` are rebuilt from every part at once, so a row made one day and a row made
later sit in one report.

Normalisation happens when the tables are built, not here: a cell's normalized score needs
the mean GT-reward return of its (task, algorithm, variant) group, which may come from
another part.
"""

from __future__ import annotations

import csv
import io
import math
import os
import platform
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from opal_pipeline.preference.methods import QUERY_METHODS
from opal_pipeline.reporting.collect import CellResult, SweepResults
from opal_pipeline.store.atomic import write_text_atomic
from opal_pipeline.store.provenance import commit_label


@dataclass(frozen=True)
class ResultRow:
    """One cell of one part. `round` is empty for the last round; accuracies are NaN where the
    cell learned no reward (baselines) or the round was not reached."""

    part: str
    variant: str
    task: str
    method: str
    algorithm: str
    seed: int
    round: str
    queries: int
    raw_return: float
    random_return: float
    heldout_accuracy_5: float
    heldout_accuracy_10: float
    heldout_accuracy_last: float
    dataset_steps: int
    rl_updates: int
    replay_buffer: str
    protocol: str
    policy_key: str
    reward_key: str
    dataset_key: str
    commit: str
    cpu: str
    dropout_output: str = ""
    """A dropout method's reward head, "linear" or "relu"; empty for every other method. Files
    exported before the column existed (session 15) read as "linear" for dropout methods: every
    dropout head was linear then."""
    deviation: str = ""
    """A change to how the row's reward was learned that its protocol does not make (e.g. "dead
    ReLU heads redrawn"); empty at the protocol. Such rows stay out of Tables 1-3 and the curves
    and are shown beside the protocol's own cells (`results_tables.deviation_tables`)."""


COLUMNS = tuple(f.name for f in fields(ResultRow))
_INT_FIELDS = {"seed", "queries", "dataset_steps", "rl_updates"}
_FLOAT_FIELDS = {"raw_return", "random_return", "heldout_accuracy_5", "heldout_accuracy_10",
                 "heldout_accuracy_last"}


class ResultsDataError(ValueError):
    """A results CSV that is not in the expected shape; the message names file, row and field."""


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU, e.g. "Intel(R) Xeon(R) Processor @ 2.00GHz (family 6 model 85, AVX-512) x2": model
    name, family and model number, widest vector ISA, CPU count. Floats and speeds differ by CPU, so
    every figure carries it; the number matters because two different Xeons can share one model
    name (sessions 5-7 ran on model 167, session 8 on model 85, 2.6x slower per thread).
    cpuinfo: the text of /proc/cpuinfo (read when None)."""
    try:
        text = Path("/proc/cpuinfo").read_text() if cpuinfo is None else cpuinfo
    except OSError:
        text = ""
    first: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if first:
                break  # the first processor's block is enough
            continue
        key, _, value = line.partition(":")
        first.setdefault(key.strip(), value.strip())
    if "model name" in first:
        flags = set(first.get("flags", "").split())
        isa = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("avx", "AVX"))
                    if flag in flags), None)
        detail = ", ".join(part for part in (
            f"family {first['cpu family']} model {first['model']}" if "cpu family" in first and "model" in first
            else None, isa) if part)
        return f"{first['model name']}{f' ({detail})' if detail else ''} x{os.cpu_count()}"
    return f"{platform.processor() or platform.machine()} x{os.cpu_count()}"


def made_at(cell: CellResult, fallback: str) -> str:
    """The commit that trained the cell's policy (its manifest's `made_by`), else `fallback`
    (artifacts made before manifests recorded it)."""
    art = cell.artifacts.get("policy")
    recorded = (art.manifest.get("made_by") or {}).get("commit") if art is not None else None
    return recorded or fallback


def default_variant(results: SweepResults, task: str, transitions: int | None = None) -> str:
    """A readable label of the scale a task ran at: protocol, data size (`transitions`, the
    dataset's own row count where known, else `dataset.steps`), RL updates, buffer."""
    s = results.sweep.settings[task]
    buffer = getattr(s.rl, "replay_buffer", None)
    protocol = getattr(results.sweep, "protocol", "opal")
    steps = s.dataset.steps if transitions is None else transitions
    return (f"protocol {protocol}, {steps:,} transitions, {s.rl.updates:,} RL updates, "
            f"{'all data' if buffer is None else f'last {buffer:,} transitions'}")


def dataset_rows(cell: CellResult) -> int | None:
    """The row count of the cell's dataset artifact (Parquet metadata only), None if absent.
    A dataset can hold fewer rows than `dataset.steps` asked for (a D4RL medium-replay level is
    the behaviour run's buffer as it is), so results record what the data held."""
    import pyarrow.parquet as pq

    from opal_pipeline.stages.dataset import DATASET_FILE

    art = cell.artifacts.get("dataset")
    return None if art is None else int(pq.ParquetFile(art.file(DATASET_FILE)).metadata.num_rows)


def _accuracy_at(cell: CellResult, round_index: int | None) -> float:
    if "reward" not in cell.artifacts:
        return float("nan")
    points = dict(cell.stage_output("reward").series.get("reward/heldout_accuracy", []))
    if not points:
        return float("nan")
    return float(points[max(points)] if round_index is None else points.get(round_index, float("nan")))


def is_dropout(method: str) -> bool:
    """Whether `method` learns its reward with the MC-dropout network."""
    known = QUERY_METHODS.get(method)
    return known is not None and known.model == "dropout"


def is_linear_paper_head(row: ResultRow) -> bool:
    """A protocol-paper dropout row learned with the linear head: not at the authors' protocol."""
    return row.protocol == "paper" and row.dropout_output == "linear"


def _dropout_output(cell: CellResult) -> str:
    return cell.experiment.settings.reward.dropout_output if is_dropout(cell.experiment.method) else ""


DEAD_HEADS_REDRAWN = "dead ReLU heads redrawn"
REWARDS_SHIFTED_NONNEGATIVE = "policy rewards shifted to a minimum of 0"
REWARDS_ZSCORED = "policy rewards centred and divided by their std"
REWARDS_NORMALISED_AUTO = "policy rewards normalised as rl.normalize_reward: auto"
NORMALISATION_DEVIATIONS = {"nonnegative": REWARDS_SHIFTED_NONNEGATIVE, True: REWARDS_ZSCORED,
                            "auto": REWARDS_NORMALISED_AUTO}
"""Under protocol paper (whose policies train on the reward as it is, `rl.normalize_reward:
false`), what each other `rl.normalize_reward` is exported as."""


def reward_deviation(cell: CellResult, protocol: str) -> str:
    """How the cell's reward departs from its `protocol`, "" for none, else "; "-joined: a
    dropout method whose dead initial ReLU head was re-drawn (`reward.dropout_dead_head:
    redraw`); under protocol paper, policies trained on a normalised reward
    (`rl.normalize_reward` other than false, NORMALISATION_DEVIATIONS; the authors' code
    trains on the reward as it is)."""
    settings = cell.experiment.settings
    found = []
    if is_dropout(cell.experiment.method) and settings.reward.dropout_dead_head == "redraw":
        found.append(DEAD_HEADS_REDRAWN)
    normalize = settings.rl.normalize_reward
    if protocol == "paper" and normalize is not False:
        found.append(NORMALISATION_DEVIATIONS[normalize])
    return "; ".join(found)


def _queries(cell: CellResult) -> int:
    """Labels behind the cell's reward: initial pairs plus queries of the rounds it used."""
    if cell.rounds is None:
        return 0
    r = cell.experiment.settings.reward
    return r.initial_pairs + r.queries_per_round * cell.rounds


def rows_from_results(results: SweepResults, part: str, variant: str | None = None,
                      commit: str | None = None, cpu: str | None = None) -> list[ResultRow]:
    """One row per evaluated cell of `results`, and per cell whose reward model finished (a
    `--until reward` part: raw_return nan, Table 3 only); other cells are left out. Each
    row's commit is `commit` when given, else its policy's recorded one, else this checkout's."""
    cpu = cpu or cpu_model()
    rows = []
    for cell in results.cells:
        e = cell.experiment
        if not math.isfinite(cell.raw_return) and "reward" not in cell.artifacts:
            continue  # neither evaluated nor a finished reward model (a reward-only part gives Table 3 rows)
        s = e.settings
        buffer = getattr(s.rl, "replay_buffer", None)
        steps = dataset_rows(cell) or s.dataset.steps
        protocol = str(getattr(results.sweep, "protocol", "opal"))
        rows.append(ResultRow(
            part=part, variant=variant or default_variant(results, e.task, steps), task=e.task, method=e.method,
            algorithm=e.algorithm, seed=e.seed, round="" if e.round is None else str(e.round),
            queries=_queries(cell), raw_return=cell.raw_return,
            random_return=results.random_returns.get(e.task, float("nan")),
            heldout_accuracy_5=_accuracy_at(cell, 5), heldout_accuracy_10=_accuracy_at(cell, 10),
            heldout_accuracy_last=_accuracy_at(cell, None), dataset_steps=steps,
            rl_updates=s.rl.updates, replay_buffer="" if buffer is None else str(buffer),
            protocol=protocol,
            policy_key=cell.cell.nodes.get("policy", ""), reward_key=cell.cell.nodes.get("reward", ""),
            dataset_key=cell.cell.nodes.get("dataset", ""), commit=commit or made_at(cell, commit_label()),
            cpu=cpu, dropout_output=_dropout_output(cell), deviation=reward_deviation(cell, protocol)))
    return rows


def _render(rows: list[ResultRow]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_cell_text(getattr(row, name)) for name in COLUMNS])
    return buffer.getvalue()


def _cell_text(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else repr(value)
    return str(value)


def write_part(rows: list[ResultRow], folder: Path | str, part: str) -> Path:
    """`folder/<part>.csv` replaced whole and atomically by `rows` (temp file, fsync, rename)."""
    if not part or any(c in part for c in "/\\") or part.startswith("."):
        raise ResultsDataError(f"part name {part!r}: expected a plain file stem such as 'table2-umaze'")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"{part}.csv"
    write_text_atomic(target, _render(rows))
    return target


LEGACY_COLUMNS: dict[str, Callable[[dict[str, str]], str]] = {
    "dropout_output": lambda record: "linear" if is_dropout(record.get("method", "")) else "",
    "deviation": lambda record: "",
}
"""Columns a file exported before they existed may lack: each one's value from the row's others."""


def _parse(path: Path, line: int, record: dict[str, str]) -> ResultRow:
    values: dict[str, Any] = {}
    for name in COLUMNS:
        text = record.get(name)
        if text is None and name in LEGACY_COLUMNS:
            text = LEGACY_COLUMNS[name](record)
        if text is None:
            raise ResultsDataError(f"{path}:{line}: field '{name}' is missing; expected columns {', '.join(COLUMNS)}")
        try:
            values[name] = int(text) if name in _INT_FIELDS else float(text) if name in _FLOAT_FIELDS else text
        except ValueError:
            kind = "an integer" if name in _INT_FIELDS else "a number"
            raise ResultsDataError(f"{path}:{line}: field '{name}' is {text!r}; expected {kind}") from None
    return ResultRow(**values)


def read_part(path: Path | str) -> list[ResultRow]:
    path = Path(path)
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or []) and c not in LEGACY_COLUMNS]
        if missing:
            raise ResultsDataError(f"{path}:1: header lacks {', '.join(missing)}; expected {', '.join(COLUMNS)}")
        return [_parse(path, i, record) for i, record in enumerate(reader, start=2)]


def unique_cells(rows: list[ResultRow]) -> tuple[list[ResultRow], list[ResultRow]]:
    """(kept, dropped): one row per (variant, deviation, task, method, algorithm, seed, round), the first
    in part order that has a policy's return (a reward-only row of an `--until reward` part
    gives way to a later part's trained cell; failing that, the first). Two parts of one table
    may both train a cell (the sweep adds the `gt` baseline to every part that normalizes by
    it); counting it twice would narrow its interval.

    Protocol paper's dropout cells: where any seed of a (variant, task, method, algorithm,
    round) has the authors' ReLU head, its linear-head rows (exported before the head was the
    protocol's) are dropped, every seed of them: one mean never mixes the two heads. A
    reward-only ReLU part so drops trained linear cells from Table 2 too: they are not at the
    protocol, and the cell reads `missing` until ReLU policies are exported."""
    with_relu = {_head_group(r) for r in rows if r.protocol == "paper" and r.dropout_output == "relu"}
    superseded_head = [is_linear_paper_head(r) and _head_group(r) in with_relu for r in rows]
    cells = [(r.variant, r.deviation, r.task, r.method, r.algorithm, str(r.seed), r.round) for r in rows]
    chosen: dict[tuple[str, ...], ResultRow] = {}
    for cell, r, old_head in zip(cells, rows, superseded_head):
        if old_head:
            continue
        held = chosen.get(cell)
        if held is None or (not math.isfinite(held.raw_return) and math.isfinite(r.raw_return)):
            chosen[cell] = r
    kept, dropped = [], []
    for cell, r in zip(cells, rows):
        (kept if chosen.get(cell) is r else dropped).append(r)
    return kept, dropped


def _head_group(r: ResultRow) -> tuple[str, ...]:
    return (r.variant, r.deviation, r.task, r.method, r.algorithm, r.round)


def read_all(folder: Path | str) -> list[ResultRow]:
    """Every row of every part under `folder`, parts in name order."""
    rows: list[ResultRow] = []
    for path in sorted(Path(folder).glob("*.csv")):
        rows.extend(read_part(path))
    return rows
