"""Committed per-cell results: rows round-trip through CSV, bad files are named, the tables
agree with hand-computed numbers, and a tiny sweep exports and rebuilds end to end."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from opal_pipeline.reporting.results_data import (ResultRow, ResultsDataError, cpu_model, read_all, read_part,
                                                  write_part)
from opal_pipeline.reporting.results_index import build_results
from opal_pipeline.reporting.results_tables import (bootstrap_interval, convergence, label_efficiency, normalized_scores,
                                                     table1, table2, table2_raw_returns, table3)

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "workflows" / "tiny.yaml"


def row(method: str, seed: int, raw: float, task: str = "maze2d-umaze", round_: str = "", queries: int = 6,
        variant: str = "v", acc5: float = float("nan"), reward_key: str = "") -> ResultRow:
    return ResultRow(part="p", variant=variant, task=task, method=method, algorithm="awr", seed=seed,
                     round=round_, queries=queries, raw_return=raw, random_return=10.0, heldout_accuracy_5=acc5,
                     heldout_accuracy_10=float("nan"), heldout_accuracy_last=float("nan"), dataset_steps=1000,
                     rl_updates=10, replay_buffer="", protocol="paper", policy_key=f"k{method}{seed}{round_}",
                     reward_key=reward_key or f"r{method}{seed}", dataset_key="d", commit="c", cpu="cpu")


def test_bootstrap_interval_of_constant_values_is_the_value_and_is_seeded():
    assert bootstrap_interval([3.0, 3.0, 3.0]) == bootstrap_interval([3.0, 3.0, 3.0])
    interval = bootstrap_interval([3.0, 3.0, 3.0])
    assert (interval.mean, interval.low, interval.high, interval.n) == (3.0, 3.0, 3.0, 3)
    wide = bootstrap_interval([0.0, 10.0, 20.0, 30.0, 40.0])
    assert wide.mean == 20.0 and 0.0 <= wide.low < 20.0 < wide.high <= 40.0
    assert bootstrap_interval([float("nan")]).n == 0


def test_normalized_scores_use_the_gt_mean_of_their_variant():
    rows = [row("gt", 0, 110.0), row("gt", 1, 90.0), row("random", 0, 55.0), row("gt", 0, 50.0, variant="w"),
            row("random", 0, 30.0, variant="w")]
    scores = normalized_scores(rows)
    assert scores[rows[2]] == pytest.approx(100 * (55 - 10) / (100 - 10))
    assert scores[rows[4]] == pytest.approx(100 * (30 - 10) / (50 - 10))


def test_table2_shows_the_paper_value_and_says_when_it_is_outside_the_interval():
    rows = [row("gt", s, 100.0) for s in range(3)] + [row("random", s, 10.0 + 9 * s) for s in range(3)]
    [table] = table2(rows)
    assert table.header == ["task", "seeds", "random"]
    cell = table.rows[0][2]  # normalized 0, 10, 20 -> mean 10; the paper's 78.2 is far outside
    assert cell.startswith("10.0 [") and "paper 78.2 (outside CI)" in cell


def test_table2_leaves_out_a_task_with_baselines_only_unless_the_paper_has_its_row():
    rows = [row("gt", s, 100.0) for s in range(2)] + [row("random", s, 50.0) for s in range(2)]
    rows += [row(m, s, 100.0, task=t) for t in ("hopper-medium", "maze2d-medium") for m in ("gt", "zero")
             for s in range(2)]  # Table 1 parts: no query method ran on these tasks
    [table] = table2(rows)
    assert sorted(r[0] for r in table.rows) == ["maze2d-medium", "maze2d-umaze"]  # the paper has medium's row
    [medium] = [r for r in table.rows if r[0] == "maze2d-medium"]
    assert "missing · paper 71.6" in medium[2]


def test_table2s_raw_returns_show_its_normalisers_and_every_method_on_the_same_tasks():
    rows = [row("gt", s, 100.0 + 10 * s) for s in range(3)] + [row("random", s, 40.0 + s) for s in range(3)]
    rows += [row("ensemble-disagreement", 0, 70.0), row("zero", 0, 5.0, task="hopper-medium")]
    [normalized] = table2(rows)
    [raw] = table2_raw_returns(rows)
    assert raw.header == ["task", "seeds", "GT", "random policy", "random", "ensemble-disagreement"]
    assert [r[0] for r in raw.rows] == [r[0] for r in normalized.rows] == ["maze2d-umaze"]
    task, seeds, gt, random_policy, trex, active = raw.rows[0]
    assert gt.startswith("110.0 [") and random_policy == "10.0" and trex.startswith("41.0 [")
    assert active == "70.0 (1 seed)" and "paper" not in "".join(raw.rows[0])  # no raw values in the paper
    assert raw.name == "table2raw_awr_v" and raw.name != normalized.name


def test_table1_degradation_matches_the_papers_formula():
    rows = [row("gt", 0, 100.0), row("avg", 0, 60.0), row("zero", 0, 40.0)]
    [table] = table1(rows)
    # max(100 - max(60, 40, 10), 0) / 100 * 100 = 40 %; the paper's maze2d-umaze: 45.9 %, both suited
    assert table.rows[0][6] == "40.0 · paper 45.9"
    assert table.rows[0][7] == "suited (as the paper)"


def test_table1_says_which_tasks_the_paper_has_no_row_for():
    [table] = table1([row(m, 0, v, task="walker2d-medium-replay") for m, v in (("gt", 100.0), ("avg", 150.0),
                                                                                  ("zero", 80.0))])
    assert table.rows[0][6] == "0.0" and table.rows[0][7] == "not suited (not in the paper)"


def test_table1_degradation_waits_for_avg_and_zero():
    """A row with GT alone (its Avg and Zero parts not run) has no degradation yet, not one
    computed against the random policy only."""
    [table] = table1([row("gt", s, 50.0 + s) for s in range(2)] + [row("avg", 0, 45.0)])
    assert table.rows[0][6] == "missing · paper 45.9" and table.rows[0][7] == "missing"


def test_convergence_tables_show_gt_returns_against_updates_and_make_no_table1():
    def at(updates, seed, raw, **changes):
        return dataclasses.replace(row("gt", seed, raw), algorithm="cql", rl_updates=updates,
                                   variant=f"{updates} updates", policy_key=f"k{updates}{seed}", **changes)

    rows = [at(5000, 0, 70.0), at(5000, 1, 74.0), at(10000, 0, 40.0), at(20000, 1, 90.0),
            at(5000, 0, 60.0, task="maze2d-medium"),  # one count only: no check
            at(5000, 0, 1.0, replay_buffer="50000"), at(9000, 0, 2.0, replay_buffer="50000")]
    umaze, buffered = convergence(rows)
    assert umaze.title.startswith("Convergence check (CQL, maze2d-umaze), protocol paper, 1,000 transitions, all data")
    assert umaze.header == ["RL updates", "seed 0", "seed 1", "mean [95% CI]", "random policy", "CPU"]
    assert [r[:3] for r in umaze.rows] == [["5,000", "70.0", "74.0"], ["10,000", "40.0", ""], ["20,000", "", "90.0"]]
    assert umaze.rows[0][3].startswith("72.0 [") and umaze.rows[1][3] == "40.0 (1 seed)"
    assert umaze.csv_rows[1][:2] == [10000, 40.0] and math.isnan(umaze.csv_rows[1][2])
    assert "last 50,000 transitions" in buffered.title and len(buffered.rows) == 2
    assert table1(rows) == []  # GT alone is no reward-sensitivity row


def test_a_convergence_point_run_again_on_another_cpu_is_shown_once_and_compared():
    def at(updates, seed, raw, cpu, part):
        return dataclasses.replace(row("gt", seed, raw), algorithm="cql", rl_updates=updates, cpu=cpu, part=part,
                                   variant=f"{updates} updates", policy_key=f"k{updates}{seed}")

    rows = [at(5000, 0, 70.0, "AMD A", "a"), at(10000, 0, 40.0, "AMD A", "a"), at(10000, 1, 41.0, "AMD A", "a"),
            at(10000, 0, 40.0, "AMD B", "b"), at(10000, 1, 43.0, "AMD B", "b"), at(20000, 0, 60.0, "AMD B", "b"),
            at(20000, 0, 60.0, "AMD B", "table2")]  # the same policy, cached by a later part on the same CPU
    (table,) = convergence(rows)
    assert [r[:3] + r[-1:] for r in table.rows] == [
        ["5,000", "70.0", "", "AMD A"], ["10,000", "40.0", "41.0", "AMD A"], ["20,000", "60.0", "", "AMD B"]]
    assert table.note == ("Seed 0 at 10,000 updates ran on AMD A (a) and AMD B (b): the same return to the last "
                          "digit (40.0). Seed 1 at 10,000 updates ran on AMD A (a) and AMD B (b): 41.0 and 43.0 "
                          "(the table shows the first).")


def test_table3_counts_each_reward_model_once():
    rows = [row("random", s, 1.0, acc5=a, reward_key=f"r{s}") for s, a in enumerate((0.8, 0.9))]
    rows.append(dataclasses.replace(rows[0], algorithm="cql", policy_key="other"))  # same reward model
    table = table3(rows)
    assert table.rows[0][3].startswith("0.850 [")


def test_table3_groups_reward_models_by_their_data_and_keeps_each_seeds_longest_model():
    short = [row("random", s, 1.0, acc5=a, queries=10, reward_key=f"five{s}") for s, a in enumerate((0.8, 0.9))]
    long = [dataclasses.replace(r, part="q", variant="other policies", queries=15, reward_key=f"ten{r.seed}",
                                heldout_accuracy_10=0.95) for r in short]
    other_data = [dataclasses.replace(short[0], dataset_key="d2", dataset_steps=5000, heldout_accuracy_5=0.5)]
    table = table3(short + long + other_data)
    by_data = {(r[0], r[2]): r[3] for r in table.rows}
    assert by_data[("protocol paper, 1,000 transitions", "5")].startswith("0.850 [")  # 2 seeds, not 4
    assert by_data[("protocol paper, 1,000 transitions", "10")].startswith("0.950 [")  # from the 15-label models
    assert by_data[("protocol paper, 5,000 transitions", "5")].startswith("0.500 (1 seed)")
    assert len(table.rows) == 4


def test_table3_takes_the_relu_head_over_a_longer_linear_model_of_another_variant():
    relu = [dataclasses.replace(row("dropout-disagreement", s, 1.0, acc5=0.7, queries=10, reward_key=f"relu{s}"),
                                dropout_output="relu") for s in range(2)]
    linear = [dataclasses.replace(r, part="q", variant="ten rounds", queries=15, reward_key=f"lin{r.seed}",
                                  heldout_accuracy_5=0.9, heldout_accuracy_10=0.95, dropout_output="linear")
              for r in relu]
    table = table3(relu + linear)
    five, ten = (dict(zip(table.header, r))["dropout-disagreement"] for r in table.rows)
    assert five.startswith("0.700 [") and "linear head" not in five
    assert ten.startswith("missing") and table.note == ""
    # without a ReLU model the linear ones stand, marked
    only_linear = table3(linear)
    assert dict(zip(only_linear.header, only_linear.rows[1]))["dropout-disagreement"].startswith("0.950 [")
    assert only_linear.note.startswith("linear head:")


def test_rows_round_trip_and_a_part_is_replaced_whole(tmp_path):
    rows = [row("gt", 0, 100.0), row("random", 1, float("nan"))]
    path = write_part(rows, tmp_path, "part-a")
    back = read_part(path)
    assert dataclasses.asdict(back[0]).keys() == dataclasses.asdict(rows[0]).keys()
    assert write_part(back, tmp_path / "again", "part-a").read_text() == path.read_text()
    assert back[0].raw_return == 100.0 and back[0].seed == 0 and math.isnan(back[1].raw_return)
    write_part(rows[:1], tmp_path, "part-a")
    assert len(read_all(tmp_path)) == 1 and not list(tmp_path.glob(".*part"))


def test_a_malformed_results_file_names_file_line_and_field(tmp_path):
    path = write_part([row("gt", 0, 100.0)], tmp_path, "bad")
    path.write_text(path.read_text().replace(",0,,6,", ",zero,,6,"))
    with pytest.raises(ResultsDataError, match=r"bad\.csv:2: field 'seed' is 'zero'; expected an integer"):
        read_part(path)
    path.write_text("part,task\np,x\n")
    with pytest.raises(ResultsDataError, match=r"bad\.csv:1: header lacks variant"):
        read_part(path)
    with pytest.raises(ResultsDataError, match="plain file stem"):
        write_part([], tmp_path, "../escape")


def test_label_efficiency_reads_every_point_on_the_seeds_all_points_have():
    rows = [row("gt", s, 100.0) for s in range(5)]
    rows += [row("random", s, 50.0 + 10 * s, queries=15) for s in range(5)]  # the last round: 5 seeds
    rows += [row("random", s, 40.0, round_="5", queries=10) for s in range(3)]  # an earlier round: 3 seeds
    rows += [row("ensemble-infogain", s, 90.0, queries=15) for s in range(5)]  # one point: no curve of its own
    [curves] = label_efficiency(rows).values()
    assert curves.seeds == (0, 1, 2)
    (ten, at_ten), (fifteen, at_fifteen) = curves.by_method["random"]
    # normalized by the gt mean 100 and random 10: seeds 0-2 read 44.4, 55.6, 66.7 at 15 labels
    assert (ten, fifteen) == (10, 15) and at_fifteen.n == 3 and at_fifteen.mean == pytest.approx(500 / 9)
    assert at_ten.mean == pytest.approx(100 * 30 / 90) and curves.by_method["ensemble-infogain"][0][1].n == 3


def test_the_figure_sets_random_beside_the_best_active_method_that_has_a_curve():
    from opal_pipeline.reporting.results_index import best_active
    from opal_pipeline.reporting.results_tables import Interval

    def at(*means):
        return [(10 * (i + 1), Interval(m, m - 1, m + 1, 3)) for i, m in enumerate(means)]

    curves = {"random": at(40.0, 45.0), "ensemble-disagreement": at(50.0, 55.0), "dropout-disagreement": at(70.0)}
    assert best_active(curves) == "ensemble-disagreement"  # dropout's end point alone is not a curve
    assert best_active({"random": at(40.0, 45.0), "dropout-disagreement": at(70.0)}) == "dropout-disagreement"
    assert best_active({"random": at(40.0)}) is None


def test_build_results_writes_index_tables_and_a_label_efficiency_figure(tmp_path):
    rows = [row("gt", s, 100.0) for s in range(2)]
    rows += [row(m, s, 40.0 + 10 * s + 20 * (q > 5), round_="" if q > 5 else "0", queries=q)
             for m in ("random", "ensemble-disagreement") for s in range(2) for q in (5, 10)]
    write_part(rows, tmp_path / "data", "demo")
    build = build_results(tmp_path / "data", tmp_path / "out")
    index = (tmp_path / "out" / "index.md").read_text()
    assert "Table 2 (AWR), v" in index and "paper 93.5" in index
    assert len(build.figures) == 1 and build.figures[0].read_bytes().startswith(b"\x89PNG")


@pytest.mark.slow
def test_a_tiny_sweep_exports_its_cells_and_rebuilds(tmp_path):
    from opal_pipeline.cli import app

    store, data = tmp_path / "store", tmp_path / "data"
    runner = CliRunner()
    swept = runner.invoke(app, ["sweep", str(TINY), "--store", str(store), "--executor", "serial"])
    assert swept.exit_code == 0, swept.output
    exported = runner.invoke(app, ["results", "export", str(TINY), "--part", "tiny", "--store", str(store),
                                   "--data", str(data), "--command", "opal-pipe sweep workflows/tiny.yaml",
                                   "--wall-time", "12.5"])
    assert exported.exit_code == 0, exported.output
    rows = read_part(data / "tiny.csv")
    assert {r.method for r in rows} >= {"gt", "random"} and all(r.policy_key and r.commit for r in rows)
    assert all(np.isfinite(r.raw_return) for r in rows)
    import json

    assert json.loads((data / "tiny.meta.json").read_text())["behaviour_data"] == {}  # no D4RL-level task
    built = runner.invoke(app, ["results", "build", "--data", str(data), "--out", str(tmp_path / "out")])
    assert built.exit_code == 0, built.output
    index = (tmp_path / "out" / "index.md").read_text()
    assert "| tiny | complete |" in index and "opal-pipe sweep workflows/tiny.yaml" in index
    bad = runner.invoke(app, ["results", "build", "--data", str(tmp_path / "nowhere")])
    assert bad.exit_code == 2 and "no such folder" in bad.output


def test_a_cell_and_seed_in_two_parts_counts_once(tmp_path):
    from dataclasses import replace

    first = [row("gt", s, 100.0 + s) for s in range(3)] + [row("random", s, 60.0) for s in range(3)]
    second = [replace(r, part="q", raw_return=0.0) for r in first if r.method == "gt"]  # the same cells again
    write_part(first, tmp_path / "data", "a")
    write_part(second, tmp_path / "data", "b")
    build = build_results(tmp_path / "data", tmp_path / "out")
    assert len(build.duplicates) == 3 and {r.part for r in build.duplicates} == {"q"}
    index = (tmp_path / "out" / "index.md").read_text()
    assert "3 rows repeat a cell and seed" in index and "101.0 [100.0, 102.0]" in index  # part a's GT only
    assert "- q: " in index and "/gt, seeds 0-2" in index  # one line per part and cell, seeds as a range


def test_seed_ranges_join_consecutive_seeds():
    from opal_pipeline.reporting.results_index import seed_ranges

    assert seed_ranges({3}) == "seed 3"
    assert seed_ranges({0, 1, 2, 4}) == "seeds 0-2, 4"
    assert seed_ranges({5, 1, 7, 6}) == "seeds 1, 5-7"


def test_a_trained_cell_beats_the_reward_only_row_of_an_earlier_part():
    """A reward-only part (Table 3: no policy, raw return NaN) that sorts first must not hide the
    policy a later part trained for the same cell and seed."""
    from dataclasses import replace

    from opal_pipeline.reporting.results_data import unique_cells

    reward_only = [replace(row("random", s, float("nan"), acc5=0.9), part="a") for s in range(2)]
    trained = [replace(row("random", s, 60.0 + s, acc5=0.8), part="b") for s in range(2)]
    again = [replace(row("random", 0, 10.0), part="c")]  # a second trained copy: the first one stays
    kept, dropped = unique_cells(reward_only + trained + again)
    assert [(r.part, r.raw_return) for r in kept] == [("b", 60.0), ("b", 61.0)]
    assert sorted(r.part for r in dropped) == ["a", "a", "c"]


def test_the_index_links_every_written_analysis_by_its_heading(tmp_path):
    write_part([row("gt", 0, 100.0), row("random", 0, 50.0)], tmp_path / "data", "demo")
    (tmp_path / "out" / "analysis").mkdir(parents=True)
    (tmp_path / "out" / "analysis" / "why.md").write_text("# Why the accuracy differs\n\nbody\n")
    build_results(tmp_path / "data", tmp_path / "out")
    index = (tmp_path / "out" / "index.md").read_text()
    assert "- [Why the accuracy differs](analysis/why.md)" in index


def test_reward_only_rows_feed_table3_and_no_score_table(tmp_path):
    rows = [row("gt", s, 100.0) for s in range(2)] + [row("random", s, 60.0, acc5=0.8) for s in range(2)]
    rows += [row("random", s, float("nan"), variant="w", acc5=0.7 + 0.1 * s, reward_key=f"w{s}", queries=11)
             for s in range(2)]  # a reward-only part that ran more rounds on the same data
    write_part(rows, tmp_path / "data", "mixed")
    build = build_results(tmp_path / "data", tmp_path / "out")
    titles = [t.title for t in build.tables]
    assert not any(t.startswith("Table 2") and ", w:" in t for t in titles)  # nothing scored in variant w
    index = (tmp_path / "out" / "index.md").read_text()
    assert "| protocol paper, 1,000 transitions | maze2d-umaze | 5 | 0.750 [0.700, 0.800]" in index


def test_the_plan_says_which_rows_are_done_and_why_the_others_are_not(tmp_path):
    from opal_pipeline.reporting.results_tables import QUERY_METHODS

    rows = [row("gt", s, 100.0) for s in range(2)] + [row("random", s, 60.0) for s in range(2)]
    write_part(rows, tmp_path / "data", "demo")
    (tmp_path / "out").mkdir()
    plan = tmp_path / "out" / "plan.csv"
    plan.write_text("table,task,algorithm,protocol,dataset_steps,rl_updates,replay_buffer,why_missing\n"
                    "2,maze2d-umaze,awr,paper,1000,10,,\n"
                    "2,maze2d-medium,awr,paper,2000000,400,50000,\"too long here, by far\"\n")
    build_results(tmp_path / "data", tmp_path / "out")
    index = (tmp_path / "out" / "index.md").read_text()
    others = ", ".join(m for m in QUERY_METHODS if m != "random")
    assert ("| 2 | maze2d-umaze | awr | paper, 1,000 transitions, 10 RL updates, all data | "
            f"partly done: 2 seeds (p); not run yet: {others} |") in index  # one method of five is not the row
    assert "not run: too long here, by far" in index
    rows += [row(method, s, 70.0) for method in QUERY_METHODS if method != "random" for s in range(2)]
    rows += [row("dropout-infogain", 2, 70.0)]  # a third seed in one column only
    write_part(rows, tmp_path / "data", "demo")
    build_results(tmp_path / "data", tmp_path / "out")
    index = (tmp_path / "out" / "index.md").read_text()
    others = ", ".join(f"{m} (2 of 3)" for m in QUERY_METHODS if m != "dropout-infogain")
    assert ("| 2 | maze2d-umaze | awr | paper, 1,000 transitions, 10 RL updates, all data | "
            f"partly done: 3 seeds (p); fewer seeds: {others} |") in index
    plan.write_text("table,task\n2,maze2d-umaze\n")
    with pytest.raises(ResultsDataError, match=r"plan.csv:2: expected the 8 fields .* 'algorithm' is missing"):
        build_results(tmp_path / "data", tmp_path / "out")


def test_the_plan_calls_a_row_with_a_column_short_of_seeds_partly_done(tmp_path):
    from opal_pipeline.reporting.results_tables import QUERY_METHODS

    rows = [row(m, s, 60.0) for m in ("gt", *QUERY_METHODS[:-1]) for s in range(3)] + [row(QUERY_METHODS[-1], 0, 60.0)]
    write_part(rows, tmp_path / "data", "demo")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "plan.csv").write_text(
        "table,task,algorithm,protocol,dataset_steps,rl_updates,replay_buffer,why_missing\n"
        "2,maze2d-umaze,awr,paper,1000,10,,two more seeds: 1 h\n")
    build_results(tmp_path / "data", tmp_path / "out")
    index = (tmp_path / "out" / "index.md").read_text()
    assert f"partly done: 3 seeds (p); fewer seeds: {QUERY_METHODS[-1]} (1 of 3). two more seeds: 1 h |" in index
    rows += [row(QUERY_METHODS[-1], s, 60.0) for s in (1, 2)]
    write_part(rows, tmp_path / "data", "demo")
    build_results(tmp_path / "data", tmp_path / "out")
    assert "| done: 3 seeds (p) |" in (tmp_path / "out" / "index.md").read_text()


def test_a_row_records_the_rows_its_dataset_held(tmp_path):
    """A medium-replay level holds the behaviour run's buffer (65,098 rows for hopper), not
    the 1M `dataset.steps` asks for; results say what the data held."""
    from types import SimpleNamespace

    import pyarrow as pa
    import pyarrow.parquet as pq

    from opal_pipeline.reporting.results_data import dataset_rows
    from opal_pipeline.stages.dataset import DATASET_FILE

    pq.write_table(pa.table({"x": [1.0, 2.0, 3.0]}), tmp_path / DATASET_FILE)
    assert dataset_rows(SimpleNamespace(artifacts={"dataset": SimpleNamespace(file=lambda name: tmp_path / name)})) == 3
    assert dataset_rows(SimpleNamespace(artifacts={"dataset": None})) is None


def test_cpu_model_tells_two_xeons_of_one_name_apart():
    """Two Xeons share the model name "Intel(R) Xeon(R) Processor"; the family/model number and the
    widest vector ISA tell them apart, read from the first processor's block only."""
    block = ("processor\t: {i}\nmodel name\t: Intel(R) Xeon(R) Processor\ncpu family\t: 6\nmodel\t\t: {m}\n"
             "flags\t\t: fpu sse avx avx2 {extra}\n\n")
    older = cpu_model(block.format(i=0, m=85, extra="avx512f") + block.format(i=1, m=85, extra="avx512f"))
    newer = cpu_model(block.format(i=0, m=167, extra="avx512f amx_tile"))
    assert older.startswith("Intel(R) Xeon(R) Processor (family 6 model 85, AVX-512) x")
    assert "model 167" in newer and older != newer
    assert "(family 25 model 1, AVX2)" in cpu_model("model name : AMD EPYC\ncpu family : 25\nmodel : 1\n"
                                                     "flags : avx avx2\n")
    assert "(" not in cpu_model("")  # no /proc/cpuinfo: the platform name alone


def test_the_committed_results_page_is_what_the_committed_rows_make(tmp_path):
    """docs/results is generated, never typed: rebuilding it from the committed per-part rows and
    plan gives the committed index and tables byte for byte (a malformed plan.csv fails here too)."""
    import shutil

    root = Path(__file__).resolve().parents[2] / "docs" / "results"
    shutil.copy(root / "plan.csv", tmp_path / "plan.csv")
    shutil.copytree(root / "analysis", tmp_path / "analysis")  # the index links the analyses it finds
    build_results(root / "data", tmp_path)
    assert (tmp_path / "index.md").read_text() == (root / "index.md").read_text(), (
        "docs/results/index.md is stale: run `opal-pipe results build`")
    for made in sorted((tmp_path / "tables").glob("*.md")):
        assert made.read_text() == (root / "tables" / made.name).read_text(), f"{made.name} is stale"


@pytest.mark.mujoco
def test_still_policy_return_normalizes_doing_nothing_against_the_committed_gt(tmp_path, capsys):
    """scripts/still_policy_return.py: action 0 in the task's env, normalized by the GT rows of
    the data folder given (two GT seeds at -10 and 0 with the random policy at -310 here)."""
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("still", root / "scripts" / "still_policy_return.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    from dataclasses import replace

    gt = [replace(row("gt", s, raw, task="halfcheetah-random"), random_return=-310.0) for s, raw in ((0, -10.0), (1, 0.0))]
    write_part(gt, tmp_path / "data", "a")
    assert script.main(["halfcheetah-random", "--episodes", "2", "--data", str(tmp_path / "data")]) == 0
    printed = capsys.readouterr().out
    still = float(printed.split("return ")[1].split(" +-")[0])
    assert abs(still) < 5.0  # standing still earns about nothing on HalfCheetah
    assert f"normalized: {100.0 * (still + 310.0) / 305.0:.1f} (GT -5.00 over 2 seeds = 100" in printed


def test_a_part_made_from_replaced_behaviour_levels_is_left_out_and_says_why(tmp_path):
    """A part records the content tag of each D4RL-level task it used (export's behaviour_data);
    once the shipped levels change, its rows leave the tables and the index names the change."""
    import json
    from dataclasses import replace

    from opal_pipeline.data.behaviour_library import data_tags

    current = data_tags(["hopper-medium"])["hopper-medium"]
    for part, tag, raw in (("now", current, 100.0), ("before", "0123456789ab", 5.0)):
        rows = [replace(row(m, s, raw if m == "gt" else raw / 2, task="hopper-medium"), part=part)
                for m in ("gt", "random") for s in range(2)]
        write_part(rows, tmp_path / "data", part)
        (tmp_path / "data" / f"{part}.meta.json").write_text(json.dumps(
            {"part": part, "status": "complete", "behaviour_data": {"hopper-medium": tag}}))
    (tmp_path / "out" / "tables").mkdir(parents=True)
    (tmp_path / "out" / "tables" / "table1_made_before.md").write_text("a table no row makes any more")
    build = build_results(tmp_path / "data", tmp_path / "out")
    assert not (tmp_path / "out" / "tables" / "table1_made_before.md").exists()
    assert set(build.superseded) == {"before"} and f"0123456789ab -> {current}" in build.superseded["before"]
    index = (tmp_path / "out" / "index.md").read_text()
    assert "| before | superseded: made from behaviour levels since replaced (hopper-medium 0123456789ab" in index
    assert "| before | superseded" in index and "0 (left out)" in index
    assert not build.duplicates  # the replaced part's cells are not read at all
    assert "100.0 [100.0, 100.0]" in index and "5.0 [" not in index


def test_a_file_from_before_the_head_and_deviation_columns_reads_linear_heads_at_the_protocol(tmp_path):
    path = write_part([row("dropout-infogain", 0, 50.0), row("random", 0, 40.0)], tmp_path, "old")
    lines = path.read_text().splitlines()
    path.write_text("\n".join(line.rsplit(",", 2)[0] for line in lines) + "\n")  # drop the last two columns
    assert "dropout_output" not in path.read_text() and "deviation" not in path.read_text()
    assert [(r.dropout_output, r.deviation) for r in read_part(path)] == [("linear", ""), ("", "")]


def test_deviation_rows_stay_out_of_the_paper_tables_and_stand_beside_the_protocols_cells(tmp_path):
    from dataclasses import replace

    from opal_pipeline.reporting.results_data import DEAD_HEADS_REDRAWN, REWARDS_SHIFTED_NONNEGATIVE

    gt = [row("gt", s, 100.0) for s in range(3)]
    protocol = [replace(row("dropout-disagreement", s, [80.0, 80.0, 10.0][s]), dropout_output="relu",
                        heldout_accuracy_last=[0.9, 0.9, 0.5][s]) for s in range(3)]
    redrawn = [replace(r, part="d", policy_key=f"x{r.seed}", deviation=DEAD_HEADS_REDRAWN,
                       raw_return=[80.0, 80.0, 82.0][r.seed], heldout_accuracy_last=[0.9, 0.9, 0.88][r.seed])
               for r in protocol]
    write_part(gt + protocol, tmp_path / "data", "a")
    shifted_gt = replace(gt[0], part="d", policy_key="g", deviation=REWARDS_SHIFTED_NONNEGATIVE, raw_return=0.0)
    write_part([*redrawn, shifted_gt], tmp_path / "data", "d")  # a deviation's GT policy is not the normaliser
    build = build_results(tmp_path / "data", tmp_path / "out")
    assert not build.duplicates  # a deviation row is its own cell, not a repeat of the protocol's
    [normalized] = [t for t in build.tables if t.name.startswith("table2_")]
    assert normalized.rows[0][2].startswith("51.9 [")  # the protocol's 77.8, 77.8, 0 alone (with the deviation: 78.5)
    deviations = [t for t in build.tables if t.name.startswith("deviation_")]
    assert len(deviations) == 2  # one per deviation
    [deviation] = [t for t in deviations if "dead-relu-heads" in t.name]
    assert deviation.header == ["task", "method", "measure", "reward learned", "seed 0", "seed 1", "seed 2",
                                "mean [95% CI]"]
    by_label = {(r[2], r[3]): r[4:] for r in deviation.rows}
    assert by_label[("normalized score", DEAD_HEADS_REDRAWN)][:3] == ["77.8", "77.8", "80.0"]
    assert by_label[("normalized score", "protocol")][:3] == ["77.8", "77.8", "0.0"]
    assert by_label[("held-out accuracy, last round", "protocol")][2] == "0.500"
    index = (tmp_path / "out" / "index.md").read_text()
    assert f"Deviation from the protocol (AWR): {DEAD_HEADS_REDRAWN}; v" in index


def test_the_authors_relu_head_replaces_every_linear_seed_of_its_cell_and_is_not_marked():
    from dataclasses import replace

    from opal_pipeline.reporting.results_data import unique_cells

    gt = [row("gt", s, 100.0) for s in range(3)]
    linear = [replace(row("dropout-disagreement", s, 50.0 + s), part="a", dropout_output="linear") for s in range(3)]
    relu = [replace(row("dropout-disagreement", s, 80.0 + s), part="b", dropout_output="relu") for s in range(2)]
    other = [replace(row("dropout-infogain", s, 30.0), part="a", dropout_output="linear") for s in range(3)]
    kept, dropped = unique_cells(gt + linear + relu + other)
    assert sorted(dropped, key=lambda r: r.seed) == linear  # seed 2 too: no mean mixes two heads
    (table,) = table2(kept)
    text = dict(zip(table.header, table.rows[0]))
    assert "linear head" not in text["dropout-disagreement"] and text["dropout-disagreement"].startswith("78.3 [77.8, 78.9]")
    assert text["dropout-infogain"].endswith("· linear head") and table.note.startswith("linear head:")
    (raw,) = table2_raw_returns(kept)
    assert dict(zip(raw.header, raw.rows[0]))["dropout-infogain"].endswith("· linear head")
    assert table2(kept[:-3])[0].note == ""  # relu only: no note


def test_slug_keeps_two_long_texts_with_one_prefix_apart():
    from opal_pipeline.reporting.results_tables import SLUG_LENGTH, slug

    prefix = "protocol paper, 1,000,000 transitions, reward learning only (the "
    umaze, cheetah = slug(prefix + "umaze row's settings)"), slug(prefix + "halfcheetah-random row's settings)")
    assert umaze != cheetah and len(umaze) <= SLUG_LENGTH and len(cheetah) <= SLUG_LENGTH
    assert umaze.startswith("protocol-paper-1-000-000-transitions-reward-learnin")
    assert slug("protocol paper, 400 RL updates") == "protocol-paper-400-rl-updates"  # short: as it was
    assert slug(prefix + "umaze row's settings)") == umaze  # stable between builds


def test_deviation_tables_of_two_long_variants_sharing_a_prefix_are_two_files(tmp_path):
    """Session 19: the umaze and halfcheetah reward-only variants once wrote one file."""
    from dataclasses import replace

    from opal_pipeline.reporting.results_data import DEAD_HEADS_REDRAWN

    prefix = "protocol paper, 1,000,000 transitions, reward learning only (the "
    rows = []
    for task, variant in (("maze2d-umaze", prefix + "umaze row's settings, 10 rounds)"),
                          ("halfcheetah-random", prefix + "halfcheetah-random row's settings, 15 rounds)")):
        for seed in range(2):
            base = replace(row("dropout-disagreement", seed, float("nan"), task=task, variant=variant),
                           dropout_output="relu", heldout_accuracy_last=0.5)
            rows += [base, replace(base, part="d", reward_key=f"x{task}{seed}", policy_key=f"x{task}{seed}",
                                   deviation=DEAD_HEADS_REDRAWN, heldout_accuracy_last=0.9)]
    write_part([r for r in rows if not r.deviation], tmp_path / "data", "a")
    write_part([r for r in rows if r.deviation], tmp_path / "data", "d")
    build_results(tmp_path / "data", tmp_path / "out")
    written = sorted((tmp_path / "out" / "tables").glob("deviation_*.md"))
    assert len(written) == 2
    assert {"maze2d-umaze" in p.read_text() for p in written} == {True, False}


@pytest.mark.parametrize("normalize,protocol,expected", [
    (False, "paper", ""), ("nonnegative", "paper", "policy rewards shifted to a minimum of 0"),
    (True, "paper", "policy rewards centred and divided by their std"),
    ("auto", "paper", "policy rewards normalised as rl.normalize_reward: auto"),
    (True, "opal", ""), ("auto", "opal", "")])
def test_under_the_paper_protocol_every_normalised_policy_reward_is_a_deviation(normalize, protocol, expected):
    """The authors' policies train on the reward as it is: any rl.normalize_reward but false is
    exported as a deviation under protocol paper (and so kept out of Tables 1-3)."""
    from types import SimpleNamespace

    from opal_pipeline.reporting.results_data import reward_deviation

    settings = SimpleNamespace(reward=SimpleNamespace(dropout_dead_head="keep"),
                               rl=SimpleNamespace(normalize_reward=normalize))
    cell = SimpleNamespace(experiment=SimpleNamespace(method="random", settings=settings))
    assert reward_deviation(cell, protocol) == expected


def test_two_tables_with_one_name_are_an_error_that_keeps_the_page_as_it_was(tmp_path, monkeypatch):
    from opal_pipeline.reporting import results_index
    from opal_pipeline.reporting.tables import Table

    write_part([row("gt", s, 100.0) for s in range(2)] + [row("random", s, 50.0) for s in range(2)],
               tmp_path / "data", "a")
    build = build_results(tmp_path / "data", tmp_path / "out")
    before = sorted(p.name for p in (tmp_path / "out" / "tables").iterdir())
    clash = build.tables[0].name
    monkeypatch.setattr(results_index, "deviation_tables", lambda rows: [Table(clash, "t", ["a"], [])])
    with pytest.raises(ValueError, match=clash):
        build_results(tmp_path / "data", tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out" / "tables").iterdir()) == before
