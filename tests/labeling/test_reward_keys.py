"""Who labelled is part of the reward key: another annotator, instruction or oracle noise
is another model; the same person resuming is the same one."""

from __future__ import annotations

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.dag import build_dag

SMALL = ["methods=[random]", "baselines=[gt]"]


def _reward(workflow, *overrides):
    [node] = [n for n in build_dag(load_sweep(workflow, [*SMALL, *overrides])).nodes.values() if n.stage == "reward"]
    return node


def test_annotator_and_instruction_are_in_a_human_reward_key(tiny_workflow):
    a = _reward(tiny_workflow, "labeler=human", "labeling.annotator=A")
    assert a.key == _reward(tiny_workflow, "labeler=human", "labeling.annotator=A", "labeling.port=0").key
    assert a.key != _reward(tiny_workflow, "labeler=human", "labeling.annotator=B").key
    assert a.key != _reward(tiny_workflow, "labeler=human", "labeling.annotator=A", "instruction=Go slow").key
    both = _reward(tiny_workflow, "labeler=human", "labeling.annotator=A", "labeling.learn_from=[A, B]")
    assert both.key != a.key and both.params.learn_from == ["A", "B"]
    assert a.params.annotator == "A" and a.params.instruction == ""


def test_oracle_noise_is_in_the_key_and_the_perfect_oracle_key_is_unchanged(tiny_workflow):
    perfect = _reward(tiny_workflow)
    assert "oracle" not in perfect.params.key_fields() and "annotator" not in perfect.params.key_fields()
    assert perfect.key == _reward(tiny_workflow, "oracle.seed=3").key  # a seed of no noise changes nothing
    keys = {_reward(tiny_workflow, f"oracle.{name}={value}").key
            for name, value in (("mistake", 0.1), ("mistake", 0.2), ("beta", 1.0), ("skip", 0.0),
                                ("equal", 0.1), ("gamma", 0.9))}
    assert len(keys) == 6 and perfect.key not in keys
    assert _reward(tiny_workflow, "oracle.mistake=0.1", "oracle.seed=1").key != \
        _reward(tiny_workflow, "oracle.mistake=0.1").key
    assert _reward(tiny_workflow, "oracle.mistake=0.1").params.oracle["mistake"] == 0.1
