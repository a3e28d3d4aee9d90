"""Resume is true: a rerun computes nothing; a change reruns exactly what lies below it."""

import shutil

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.sweep_runner import run_sweep


def quiet(*args):
    pass


def test_rerun_computes_nothing_and_changes_rerun_only_downstream(tiny_workflow, store):
    first = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    assert first.ok and first.count("computed") == len(first.dag.nodes) == 16
    assert first.table and "maze2d-umaze (awr)" in first.table

    again = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    assert again.count("computed") == 0 and again.count("cached") == 16
    assert [s.normalized for s in again.scores] == [s.normalized for s in first.scores]

    changed = run_sweep(load_sweep(tiny_workflow, ["rl.updates=60"]), str(store), executor="serial", printer=quiet)
    assert changed.computed_stages() == ["evaluate"] * 4 + ["policy"] * 4

    reward = run_sweep(load_sweep(tiny_workflow, ["reward.rounds=1"]), str(store), executor="serial", printer=quiet)
    assert reward.computed_stages() == sorted(["reward"] * 2 + ["relabel"] * 2 + ["policy"] * 2 + ["evaluate"] * 2)


def test_interrupted_sweep_recomputes_only_unfinished(tiny_workflow, store):
    full = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    # Simulate a kill after the reward stages: drop every artifact below them.
    for stage in ("relabel", "policy", "evaluate"):
        shutil.rmtree(store / "artifacts" / stage)
    resumed = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    assert resumed.count("cached") == 5  # transitions, dataset, pool, 2 reward models
    assert sorted(resumed.computed_stages()) == sorted(["relabel"] * 2 + ["policy"] * 4 + ["evaluate"] * 5)
    assert [s.normalized for s in resumed.scores] == [s.normalized for s in full.scores]


def test_failed_stage_skips_dependents_and_retry_finishes(tiny_workflow, store, monkeypatch):
    from opal_pipeline.stages import registry
    from opal_pipeline.stages.base import StageDef

    original = registry.STAGES["reward"]

    def broken(ctx):
        if ctx.params.method == "random":
            raise RuntimeError("injected failure")
        return original.run(ctx)

    monkeypatch.setitem(registry.STAGES, "reward", StageDef("reward", original.version, broken, original.params))
    failed = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    assert not failed.ok
    assert failed.count("failed") == 1 and failed.count("skipped") == 3  # relabel, policy, evaluate
    assert "injected failure" in next(o.error for o in failed.outcomes.values() if o.status == "failed")
    assert failed.count("computed") == 12  # every independent cell finished
    monkeypatch.setitem(registry.STAGES, "reward", original)
    retry = run_sweep(load_sweep(tiny_workflow), str(store), executor="serial", printer=quiet)
    assert retry.ok and sorted(retry.computed_stages()) == ["evaluate", "policy", "relabel", "reward"]


def test_policy_rounds_reuse_one_reward_model(tiny_workflow, store):
    sweep = load_sweep(tiny_workflow, ["reward.policy_rounds=[0, 1]", "methods=[ensemble-disagreement]"])
    assert [e.round for e in sweep.experiments() if e.method == "ensemble-disagreement"] == [None, 0, 1]
    result = run_sweep(sweep, str(store), executor="serial", printer=quiet)
    assert result.ok
    assert result.computed_stages().count("reward") == 1 and result.computed_stages().count("relabel") == 3
    # the table holds last-round cells only; the round cells still get normalized scores
    assert sum(1 for s in result.scores if s.round is not None) == 2
    assert [line.split(" |")[0] for line in result.curve_table.splitlines()[2:]] == [
        "| maze2d-umaze (awr, round 0)", "| maze2d-umaze (awr, round 1)"]
    assert "round" not in result.table


def test_a_curve_part_can_leave_the_last_round_policy_to_another_part(tiny_workflow, store):
    """reward.last_round_policy: false trains the earlier rounds' policies only: the curve's end
    point costs nothing twice, and the reward model's key (the model is shared) is unchanged."""
    settings = ["reward.policy_rounds=[0]", "methods=[ensemble-disagreement]"]
    curve = load_sweep(tiny_workflow, [*settings, "reward.last_round_policy=false"])
    result = run_sweep(curve, str(store), executor="serial", printer=quiet)
    assert result.ok and result.computed_stages().count("relabel") == 1
    assert [s.round for s in result.scores if s.method == "ensemble-disagreement"] == [0]
    assert "| maze2d-umaze (awr, round 0) |" in result.curve_table  # its scores print as the curve
    assert "ensemble-disagreement" in result.table and "(awr, round" not in result.table  # Table 2 stays last-round
    full = run_sweep(load_sweep(tiny_workflow, settings), str(store), executor="serial", printer=quiet)
    assert full.ok and sorted(full.computed_stages()) == ["evaluate", "policy", "relabel"]  # the last round only


def policy_files(store):
    """{policy key: (policy.safetensors sha256, the manifest's resumed_from_update)}."""
    import json

    out = {}
    for manifest in (store / "artifacts" / "policy").glob("*/manifest.json"):
        data = json.loads(manifest.read_text())
        out[manifest.parent.name] = (data["files"]["policy.safetensors"], data.get("resumed_from_update"))
    return out


ALONE = ["rl.batched_policies=false", "rl.checkpoint_every=20", "algorithms=[cql]",
         "rl.params={cql: {actor_hidden: [16], critic_hidden: [16], n_sampled_actions: 2}}"]


def test_killed_and_longer_policy_runs_go_on_from_their_checkpoints(tiny_workflow, tmp_path, monkeypatch):
    """A policy stage killed after its first checkpoint resumes there on the rerun, and a run of
    more updates goes on from a shorter run's end; both give the bytes a run straight through
    gives (a fresh store)."""
    from typer.testing import CliRunner

    from opal_pipeline.cli import app
    from opal_pipeline.rl.checkpoints import CheckpointFolder

    straight_store, store = tmp_path / "straight", tmp_path / "store"
    straight = run_sweep(load_sweep(tiny_workflow, ALONE + ["rl.updates=70"]), str(straight_store),
                         executor="serial", printer=quiet)
    assert straight.ok
    expected = {key: digest for key, (digest, _) in policy_files(straight_store).items()}
    assert len(expected) == 4

    original_save = CheckpointFolder.save

    def killed_after_first_checkpoint(self, checkpoint, end=False):
        original_save(self, checkpoint, end)
        raise RuntimeError("killed after a checkpoint")

    monkeypatch.setattr(CheckpointFolder, "save", killed_after_first_checkpoint)
    failed = run_sweep(load_sweep(tiny_workflow, ALONE + ["rl.updates=30"]), str(store),
                       executor="serial", printer=quiet)
    assert not failed.ok and failed.count("failed") == 4  # each policy died at update 20
    shown = CliRunner().invoke(app, ["status", str(tiny_workflow), "--store", str(store),
                                     *(arg for s in ALONE + ["rl.updates=30"] for arg in ("--set", s))])
    assert shown.exit_code == 0, shown.output
    assert shown.output.count("(checkpoint at update 20 of 30)") == 4
    monkeypatch.setattr(CheckpointFolder, "save", original_save)
    rerun = run_sweep(load_sweep(tiny_workflow, ALONE + ["rl.updates=30"]), str(store),
                      executor="serial", printer=quiet)
    assert rerun.ok
    assert {resumed for _, resumed in policy_files(store).values()} == {20}

    longer = run_sweep(load_sweep(tiny_workflow, ALONE + ["rl.updates=70"]), str(store),
                       executor="serial", printer=quiet)
    assert longer.ok and sorted(longer.computed_stages()) == ["evaluate"] * 4 + ["policy"] * 4
    found = policy_files(store)
    assert {key: digest for key, (digest, _) in found.items() if key in expected} == expected
    assert sorted(resumed for key, (_, resumed) in found.items() if key in expected) == [30] * 4
