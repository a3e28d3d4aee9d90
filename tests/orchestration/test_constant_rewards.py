"""A learned reward that is one value everywhere (a dead ReLU dropout head) is named at the
end of the sweep, not scored silently."""

from __future__ import annotations

import json

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.dag import build_dag
from opal_pipeline.orchestration.execute import NodeOutcome
from opal_pipeline.orchestration.summary import constant_rewards
from opal_pipeline.orchestration.sweep_runner import run_sweep
from opal_pipeline.preference.dead_head import MAX_DEAD_SHARE
from opal_pipeline.stages.base import StageOutput


def outcome(key: str, mean: float, std: float, status: str = "cached") -> NodeOutcome:
    return NodeOutcome(key, "relabel", status, output=StageOutput(
        metrics={"relabel/reward_mean": mean, "relabel/reward_std": std}))


def test_only_a_finished_constant_learned_reward_is_named(tiny_workflow):
    dag = build_dag(load_sweep(tiny_workflow, ["methods=[random,ensemble-disagreement]", "seeds=[0,1]"]))
    relabels = sorted((n for n in dag.nodes.values() if n.stage == "relabel"), key=lambda n: n.label)
    assert len(relabels) >= 3
    dead, alive, failed = relabels[:3]
    outcomes = {dead.key: outcome(dead.key, 0.0, 0.0), alive.key: outcome(alive.key, 0.0, 0.02),
                failed.key: outcome(failed.key, 0.0, 0.0, status="failed")}
    assert constant_rewards(dag, outcomes) == [f"{dead.label} (every reward 0)"]
    big = outcome(alive.key, 3000.0, 1e-4)  # float32 rounding of a large constant is not spread
    assert constant_rewards(dag, {alive.key: big}) == [f"{alive.label} (every reward 3000)"]
    assert constant_rewards(dag, {}) == []


@pytest.mark.slow
def test_a_dead_initial_relu_head_stays_dead_unless_redrawn(tiny_workflow, tmp_path):
    """Seed 2's tiny ReLU head gives 0 on every maze state at initialisation: kept, no pair can
    train it and the relabelled reward is 0 everywhere; redrawn, the reward learns (and says which draw)."""
    from opal_pipeline.reporting.collect import collect
    from opal_pipeline.reporting.results_data import DEAD_HEADS_REDRAWN, rows_from_results

    relabels, rewards, deviations = {}, {}, {}
    for mode in ("keep", "redraw"):
        sweep = load_sweep(tiny_workflow, ["methods=[dropout-disagreement]", "baselines=[]", "seeds=[2]",
                                           "reward.dropout_output=relu", f"reward.dropout_dead_head={mode}"])
        result = run_sweep(sweep, str(tmp_path / mode), executor="serial", printer=lambda *a: None, until="relabel")
        assert result.ok
        by_stage = {o.stage: o.output.metrics for o in result.outcomes.values()}
        relabels[mode], rewards[mode] = by_stage["relabel"], by_stage["reward"]
        deviations[mode] = {r.deviation for r in rows_from_results(collect(sweep, tmp_path / mode), "p", cpu="c")}
    assert relabels["keep"]["relabel/reward_std"] == 0.0 == relabels["keep"]["relabel/reward_mean"]
    assert "reward/init_draw" not in rewards["keep"]
    assert relabels["redraw"]["relabel/reward_std"] > 0.0
    assert rewards["redraw"]["reward/zero_share_at_first_draw"] == 1.0
    assert rewards["redraw"]["reward/init_draw"] >= 1
    assert rewards["redraw"]["reward/zero_share_at_init"] <= MAX_DEAD_SHARE
    model = json.loads(next((tmp_path / "redraw" / "artifacts" / "reward").glob("*/model.json")).read_text())
    assert model["init_draw"] == rewards["redraw"]["reward/init_draw"]
    assert deviations == {"keep": {""}, "redraw": {DEAD_HEADS_REDRAWN}}  # exported rows say which they are
