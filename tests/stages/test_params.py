"""Every stage's typed params against its key: each keyed field changes the key, each unkeyed
field does not, and nothing outside the params (threads, run options, logging) does."""

from __future__ import annotations

import dataclasses

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.dag import build_dag, node_key
from opal_pipeline.stages import behaviour
from opal_pipeline.stages.params import KEYED, WHEN_SET, StageParams
from opal_pipeline.stages.registry import STAGES

ONE_OF_EACH = ["methods=[random]", "baselines=[gt]"]


def perturbed(value):
    """A different value of the same kind (None becomes a string: a set variant)."""
    if value is None:
        return "set"
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 2 + 1
    if isinstance(value, str):
        return value + "-other"
    if isinstance(value, (list, tuple)):
        return [*value, *(value[:1] or [1])]
    if isinstance(value, dict):
        return {**value, "other": 1}
    raise TypeError(f"no perturbation for {value!r}")


def sample_nodes(tiny_workflow):
    """(stage, params, inputs) of one node of every stage: a sweep's seven and `behaviour`."""
    dag = build_dag(load_sweep(tiny_workflow, ONE_OF_EACH))
    nodes = {}
    for node in dag.nodes.values():
        if node.stage == "evaluate" and node.params.policy is not None:
            continue  # the random-policy evaluation: keep the policy's one, with an input
        nodes.setdefault(node.stage, (node.params, node.inputs))
    nodes["behaviour"] = (behaviour.behaviour_params("hopper"), {})
    return nodes


def test_every_stage_declares_frozen_params(tiny_workflow):
    nodes = sample_nodes(tiny_workflow)
    assert set(nodes) == set(STAGES)
    for name, definition in STAGES.items():
        assert issubclass(definition.params, StageParams) and definition.params.__dataclass_params__.frozen, name
        assert isinstance(nodes[name][0], definition.params)


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_each_keyed_field_changes_the_key_and_no_unkeyed_one_does(tiny_workflow, stage):
    params, inputs = sample_nodes(tiny_workflow)[stage]
    base = node_key(stage, params, inputs)
    assert base == node_key(stage, dataclasses.replace(params), inputs)  # rebuilding changes nothing
    for f in dataclasses.fields(params):
        other = dataclasses.replace(params, **{f.name: perturbed(getattr(params, f.name))})
        changed = node_key(stage, other, inputs) != base
        keyed = f.metadata.get(KEYED, True)
        assert changed == keyed, f"{stage}.{f.name}: {'keyed' if keyed else 'not keyed'} but the key " \
                                 f"{'did not change' if keyed else 'changed'}"
        if f.metadata.get(WHEN_SET) and getattr(params, f.name) is None:
            assert f.name not in params.key_fields()  # unset variants leave older keys as they were


def test_logging_threads_and_run_options_leave_every_key_alone(tiny_workflow):
    keys = sorted(build_dag(load_sweep(tiny_workflow, ONE_OF_EACH)).nodes)
    for setting in ("rl.log_every=7", "rl.threads=2", "reward.threads=2", "rl.device=cpu", "rl.group_size=3",
                    "rl.batched_policies=false", "reward.policy_rounds=[0]", "labeling.port=0",
                    "reward.last_round_policy=false"):
        extra = ["reward.policy_rounds=[0]"] if setting.startswith("reward.last_round_policy") else []
        dag = build_dag(load_sweep(tiny_workflow, [*ONE_OF_EACH, setting, *extra]))
        if setting.startswith("reward.policy_rounds"):  # adds round-0 relabel/policy/evaluate nodes
            assert set(keys) <= set(dag.nodes), setting
        elif setting.startswith("reward.last_round_policy"):  # drops the method's last-round cell, no more
            last_round_cell = {key for key, node in build_dag(load_sweep(tiny_workflow, ONE_OF_EACH)).nodes.items()
                               if node.stage in ("relabel", "policy", "evaluate") and "/random/" in node.label}
            assert set(keys) - set(dag.nodes) == last_round_cell and last_round_cell, setting
        else:
            assert sorted(dag.nodes) == keys, setting


def test_a_stage_refuses_another_stages_params(tiny_workflow):
    params, inputs = sample_nodes(tiny_workflow)["relabel"]
    with pytest.raises(TypeError, match="stage 'policy' takes PolicyParams, got RelabelParams"):
        node_key("policy", params, inputs)


def test_a_relu_dropout_head_rekeys_dropout_rewards_only(tiny_workflow):
    def reward_keys(*settings):
        dag = build_dag(load_sweep(tiny_workflow, ["methods=[random,dropout-disagreement]", "baselines=[]",
                                                   *settings]))
        return {n.params.method: (key, n.params) for key, n in dag.nodes.items() if n.stage == "reward"}

    linear, relu = reward_keys(), reward_keys("reward.dropout_output=relu")
    assert linear["random"][0] == relu["random"][0]  # an ensemble has no dropout head: its key stays
    assert relu["random"][1].dropout_output is None
    assert linear["dropout-disagreement"][0] != relu["dropout-disagreement"][0]
    assert linear["dropout-disagreement"][1].dropout_output is None  # linear: the keys of older rewards
    assert relu["dropout-disagreement"][1].key_fields()["dropout_output"] == "relu"
    assert reward_keys("reward.dropout_output=linear") == linear


def test_redrawing_a_dead_relu_head_rekeys_dropout_rewards_only(tiny_workflow):
    def reward_keys(*settings):
        dag = build_dag(load_sweep(tiny_workflow, ["methods=[random,dropout-disagreement]", "baselines=[]",
                                                   "reward.dropout_output=relu", *settings]))
        return {n.params.method: (key, n.params) for key, n in dag.nodes.items() if n.stage == "reward"}

    kept, redrawn = reward_keys(), reward_keys("reward.dropout_dead_head=redraw")
    assert reward_keys("reward.dropout_dead_head=keep") == kept  # keep: the keys of older rewards
    assert kept["dropout-disagreement"][1].dropout_dead_head is None
    assert kept["random"][0] == redrawn["random"][0] and redrawn["random"][1].dropout_dead_head is None
    assert kept["dropout-disagreement"][0] != redrawn["dropout-disagreement"][0]
    assert redrawn["dropout-disagreement"][1].key_fields()["dropout_dead_head"] == "redraw"


# The fields each stage always keys (set variants, keyed only when not None, are left out).
# A field added to this list rekeys every artifact of that stage in every user's store: give a
# new setting keyed_when_set (None keeps older keys) or not_keyed instead, or bump the stage's
# version and say so. Session 21's reward.last_round_policy rekeyed every reward this way.
ALWAYS_KEYED = {
    "behaviour": ["env", "seed", "sac", "online"],
    "dataset": ["task", "supervisor"],
    "evaluate": ["task", "episodes", "max_steps", "seed", "supervisor"],
    "policy": ["algorithm", "algorithm_params", "updates", "batch_size", "normalize_reward", "replay_buffer",
               "reward_source", "seed"],
    "query_pool": ["snippet_length", "pool_snippets", "pool_pairs", "heldout_pairs", "pool_fraction",
                   "pool_layout", "seed"],
    "relabel": ["round"],
    "reward": ["hidden_sizes", "ensemble_size", "dropout", "dropout_passes", "dropout_mask", "initial_pairs",
               "initial_epochs", "rounds", "queries_per_round", "epochs_per_round", "batch_size", "learning_rate",
               "weight_decay", "fresh_optimizer", "member_initial_pairs", "remove_queried", "rationality",
               "entropy_base", "correlation_sample", "method", "model", "acquisition", "seed", "labeler"],
    "transitions": [],
}


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_a_new_setting_does_not_rekey_cached_artifacts(stage):
    always = [f.name for f in dataclasses.fields(STAGES[stage].params)
              if f.metadata.get(KEYED, True) and not f.metadata.get(WHEN_SET)]
    assert always == ALWAYS_KEYED[stage], \
        f"{stage}: the always-keyed fields changed, which rekeys every cached {stage} artifact"


def test_inherited_config_fields_are_declared_by_the_params(tiny_workflow):
    """RewardParams inherits RewardConfig: a config field it does not redeclare is keyed by default."""
    params, _ = sample_nodes(tiny_workflow)["reward"]
    assert "last_round_policy" not in params.key_fields() and "policy_rounds" not in params.key_fields()
