"""Every query method of the paper, interchangeable in one workflow, end to end."""

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep
from opal_pipeline.preference.methods import QUERY_METHODS

pytestmark = pytest.mark.slow


def test_all_five_methods_run_and_log_per_round_metrics(tiny_workflow, store):
    methods = "[" + ", ".join(QUERY_METHODS) + "]"
    sweep = load_sweep(tiny_workflow, [f"methods={methods}", "reward.dropout_passes=5", "reward.queries_per_round=2"])
    result = run_sweep(sweep, str(store), executor="serial", printer=lambda *a: None)
    assert result.ok
    rewards = [o for o in result.outcomes.values() if o.stage == "reward"]
    assert len(rewards) == 5
    for outcome in rewards:
        series = outcome.output.series
        assert [s for s, _ in series["reward/heldout_accuracy"]] == [0, 1, 2]
        assert [v for _, v in series["reward/labels"]] == [5, 7, 9]  # 5 initial + 2 per round
        assert "reward/gt_correlation" in series and "reward/query_value" in series
    header = result.table.splitlines()[0]
    assert all(f"| {m} |" in header for m in QUERY_METHODS)  # methods are the columns
