"""The report of a tiny sweep: its Table 2 matches MLflow's metrics, it is logged to the
parent run, and a partly done sweep marks what is missing."""

from __future__ import annotations

import csv
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from opal_pipeline.cli import app
from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep
from opal_pipeline.reporting.build import build_report
from opal_pipeline.tracking.mlflow_tracker import MlflowTracker, default_tracking_uri

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "workflows" / "tiny.yaml"
ROUNDS = ["reward.policy_rounds=[0,1]"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """The tiny sweep with policies on rounds 0, 1 and the last (2), tracked to SQLite."""
    store = tmp_path_factory.mktemp("report") / "store"
    sweep = load_sweep(TINY, ROUNDS)
    result = run_sweep(sweep, str(store), MlflowTracker(default_tracking_uri(store), sweep.name,
                                                        artifact_root=store / "mlruns"),
                       executor="serial", printer=lambda *a: None)
    assert result.ok
    return store, result


def _child_runs(store: Path):
    tracker = MlflowTracker(default_tracking_uri(store), "tiny")
    runs = tracker.client.search_runs([tracker.experiment_id])
    parent = next(r for r in runs if "mlflow.parentRunId" not in r.data.tags)
    return tracker.client, parent, [r for r in runs if "mlflow.parentRunId" in r.data.tags]


@pytest.mark.slow
def test_report_tables_match_mlflow_and_are_logged(swept, tmp_path):
    store, sweep_result = swept
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", str(TINY), "--store", str(store), "--out", str(out),
                                      *[a for s in ROUNDS for a in ("--set", s)]])
    assert result.exit_code == 0, result.output
    assert "8/8 cells complete" in result.output and "logged under artifacts 'report/'" in result.output
    client, parent, children = _child_runs(store)

    # Table 2 (CSV) against eval/normalized_score of the last-round child runs
    with open(out / "table2_normalized.csv") as handle:
        row = next(csv.DictReader(handle))
    assert (row["task"], row["algorithm"]) == ("maze2d-umaze", "awr")
    for method in ("random", "ensemble-disagreement", "gt", "zero"):
        values = [r.data.metrics["eval/normalized_score"] for r in children
                  if r.data.params["method"] == method and r.data.params["policy_round"] == "last"]
        assert len(values) == 1
        assert float(row[f"{method}_mean"]) == pytest.approx(np.mean(values), abs=1e-9)
        assert float(row[f"{method}_std"]) == pytest.approx(np.std(values), abs=1e-9)
    learned = {m: float(row[f"{m}_mean"]) for m in ("random", "ensemble-disagreement")}
    assert row["best"] == max(learned, key=learned.get)
    # the Markdown is the table `opal-pipe sweep` printed, best in bold
    table2 = (out / "table2_normalized.md").read_text()
    assert sweep_result.table in table2 and f"**{row[row['best'] + '_mean'][:4]}" in table2
    assert "<strong>" in (out / "table2_normalized.html").read_text()
    assert "Degradation %" in (out / "table1_degradation.md").read_text()

    # held-out accuracy (CSV) against the reward/heldout_accuracy history (step = round)
    with open(out / "heldout_accuracy.csv") as handle:
        accuracy = list(csv.DictReader(handle))
    assert {int(a["round"]) for a in accuracy} == {2}  # 5 and 10 capped at the 2 rounds that ran
    for a in accuracy:
        run = next(r for r in children if r.data.params["method"] == a["method"]
                   and r.data.params["policy_round"] == "last")
        history = {m.step: m.value for m in client.get_metric_history(run.info.run_id, "reward/heldout_accuracy")}
        assert float(a["mean"]) == pytest.approx(history[int(a["round"])])

    figures = {p.name for p in (out / "figures").iterdir()}
    for name in ("curve_score_maze2d-umaze_awr.png", "curve_accuracy_maze2d-umaze.png",
                 "reward_heatmap_maze2d-umaze.png", "queries_maze2d-umaze_random.png",
                 "queries_maze2d-umaze_ensemble-disagreement.png", "rollouts_maze2d-umaze.png"):
        assert name in figures and (out / "figures" / name).read_bytes()[:8] == PNG
    index = (out / "index.md").read_text()
    assert "figures/curve_score_maze2d-umaze_awr.png" in index and "Nothing: every stage" in index
    assert 'src="figures/rollouts_maze2d-umaze.png"' in (out / "index.html").read_text()

    logged = {f.path for f in client.list_artifacts(parent.info.run_id, "report")}
    assert {"report/index.md", "report/index.html", "report/table2_normalized.csv", "report/figures"} <= logged


@pytest.mark.slow
def test_partial_sweep_marks_missing(swept, tmp_path):
    store, result = swept
    partial = tmp_path / "store"
    shutil.copytree(store / "artifacts", partial / "artifacts")
    sweep = load_sweep(TINY, ROUNDS)
    cells = {c.experiment.name: c for c in result.dag.cells}
    learned = cells["maze2d-umaze/ensemble-disagreement/awr/seed0"]
    shutil.rmtree(partial / "artifacts" / "evaluate" / learned.nodes["evaluate"])  # its policy is kept
    for cell in result.dag.cells:  # the random method stopped in its reward stage: nothing below it exists
        if cell.experiment.method == "random":
            for stage in ("reward", "relabel", "policy", "evaluate"):
                shutil.rmtree(partial / "artifacts" / stage / cell.nodes[stage], ignore_errors=True)

    report = build_report(sweep, partial, tmp_path / "out")
    md = (tmp_path / "out" / "table2_normalized.md").read_text()
    assert "| maze2d-umaze (awr) | missing | missing | 100.0 ± 0.0 |" in md  # random lost its reward model
    assert not report.results.complete
    index = (tmp_path / "out" / "index.md").read_text()
    assert "4/8 cells complete" in index
    assert "- maze2d-umaze/ensemble-disagreement/awr/seed0: evaluate" in index
    assert "- maze2d-umaze/random/awr/seed0: reward, relabel, policy, evaluate" in index
    assert "- maze2d-umaze/random/awr/seed0/round1: reward, relabel, policy, evaluate" in index
    assert "random: policy missing" in index  # the rollout figure names the panel it lacks
    assert "maze2d-umaze / random: active queries (preferred blue, other red)*: not drawn — reward model missing" \
        in index
    drawn = {i.path.name for i in report.items if not i.missing}
    assert {"reward_heatmap_maze2d-umaze.png", "rollouts_maze2d-umaze.png",
            "queries_maze2d-umaze_ensemble-disagreement.png"} <= drawn
    assert 'class="missing"' in (tmp_path / "out" / "index.html").read_text()


def test_table_formats_bold_and_missing(tmp_path):
    from opal_pipeline.reporting.tables import Table

    table = Table("t", "title", ["task", "a", "b"], [["x", "1.0 ± 0.1", "missing"]], bold={(0, 1)},
                  csv_header=["task", "a_mean", "b_mean"], csv_rows=[["x", 1.0, math.nan]])
    assert table.markdown().splitlines()[-1] == "| x | **1.0 ± 0.1** | missing |"
    assert table.csv() == "task,a_mean,b_mean\nx,1.0,\n"
    assert "<td><strong>1.0 ± 0.1</strong></td><td class=\"missing\">missing</td>" in table.html()
    paths = table.write(tmp_path)
    assert sorted(p.suffix for p in paths.values()) == [".csv", ".html", ".md"]


def test_accuracy_rounds_follow_the_paper_or_what_ran():
    from opal_pipeline.reporting.tables import accuracy_rounds

    assert accuracy_rounds(10) == [5, 10] and accuracy_rounds(20) == [5, 10]
    assert accuracy_rounds(7) == [5, 7] and accuracy_rounds(2) == [2]
