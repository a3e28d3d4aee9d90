"""A learned reward that is one value everywhere (a dead ReLU dropout head) is named at the
end of the sweep, not scored silently."""

from __future__ import annotations

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.dag import build_dag
from opal_pipeline.orchestration.execute import NodeOutcome
from opal_pipeline.orchestration.summary import constant_rewards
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
