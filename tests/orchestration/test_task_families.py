"""One tiny sweep per new task family (constrained maze, open-maze behaviour, CartPole
behaviour, MuJoCo random data) runs end to end, with the task's own ground truth."""

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("task", ["maze2d-medium-constrained", "open-maze-ccw-orbit", "cartpole-balance",
                                  "halfcheetah-random"])
def test_task_family_end_to_end(tiny_workflow, store, task):
    sweep = load_sweep(tiny_workflow, [f"tasks=[{task}]", "methods=[ensemble-disagreement]", "baselines=[gt]",
                                       "overrides={}", "reward.initial_pairs=4", "reward.queries_per_round=2"])
    result = run_sweep(sweep, str(store), executor="serial", printer=lambda *a: None)
    assert result.ok, {o.stage: o.error for o in result.outcomes.values() if o.error}
    assert f"| {task} (awr) |" in result.table
    gt = [s for s in result.scores if s.method == "gt"]
    assert gt and gt[0].normalized == pytest.approx(100.0)
