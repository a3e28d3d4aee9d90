"""Batched policies end to end: per-cell artifacts under the same keys as one-at-a-time runs,
resume after a group dies half-way, the split when memory is short, the unstackable notice."""

import json
import shutil

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration import groups
from opal_pipeline.orchestration.faults import FAULT_ENV
from opal_pipeline.orchestration.sweep_runner import run_sweep
from opal_pipeline.stages import policy_group

pytestmark = pytest.mark.slow

MIXED = ["methods=[random]", "baselines=[gt, zero, avg]"]  # 4 policies: one learned reward, three variants


def policy_manifests(store):
    return {m.parent.name: json.loads(m.read_text()) for m in (store / "artifacts" / "policy").glob("*/manifest.json")}


def artifact_hashes(store):
    return {key: {name: meta["sha256"] for name, meta in m["files"].items()}
            for stage in ("policy", "evaluate")
            for key, m in {p.parent.name: json.loads(p.read_text())
                           for p in (store / "artifacts" / stage).glob("*/manifest.json")}.items()}


def test_group_publishes_per_cell_artifacts_that_one_at_a_time_runs_reuse(tiny_workflow, store, monkeypatch):
    lines = []
    batched = run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lines.append)
    assert batched.ok and batched.computed_stages().count("policy") == 4
    manifests = policy_manifests(store)
    assert len(manifests) == 4 and all(m["group"]["members"] == 4 == m["group"]["trained_with"]
                                       for m in manifests.values())
    assert sorted(m["label"] for m in manifests.values()) == sorted(c.experiment.name for c in batched.dag.cells)

    alone = run_sweep(load_sweep(tiny_workflow, [*MIXED, "rl.batched_policies=false"]), str(store),
                      executor="serial", printer=lines.append)
    assert alone.ok and alone.count("computed") == 0  # the same keys: batching is only scheduling

    lost = sorted(manifests)[:2]
    for key in lost:
        shutil.rmtree(store / "artifacts" / "policy" / key)
    monkeypatch.setattr(policy_group, "available_memory_bytes", lambda: 1)  # not even two fit
    lines.clear()
    resumed = run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lines.append)
    assert resumed.ok and resumed.computed_stages() == ["policy", "policy"]  # evaluations stay cached
    assert any("policy group of 2" in line and "split into 2 groups of up to 1" in line for line in lines)
    again = policy_manifests(store)
    assert all(again[k]["group"] == {"members": 2, "trained_with": 1, "threads": again[k]["group"]["threads"]}
               for k in lost)
    assert {k: set(again[k]["files"]) for k in lost} == {k: set(manifests[k]["files"]) for k in lost}
    # trained alone the lost two equal their group-of-4 selves up to float rounding (batched GEMMs)


def test_a_member_left_to_train_alone_equals_its_group_self_bit_for_bit(tiny_workflow, store):
    """A driver killed between two members' publishes leaves the rest to train alone when the
    sweep resumes (the chaos soak caught one such run, session 6). Content addressing wants its
    artifact to equal the one its group would have made, to the bit."""
    assert run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lambda *a: None).ok
    before = artifact_hashes(store)
    lost = sorted(policy_manifests(store))[0]
    shutil.rmtree(store / "artifacts" / "policy" / lost)
    resumed = run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lambda *a: None)
    assert resumed.ok and resumed.computed_stages() == ["policy"]
    assert policy_manifests(store)[lost]["group"]["members"] == 1
    assert artifact_hashes(store) == before


def test_group_failing_half_way_keeps_the_published_and_resume_trains_the_rest(tiny_workflow, store, monkeypatch):
    real = groups.write_policy
    calls = []

    def dies_on_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("injected: the worker dies while publishing")
        return real(*args, **kwargs)

    monkeypatch.setattr(groups, "write_policy", dies_on_second)
    broken = run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lambda *a: None)
    assert broken.computed_stages().count("policy") == 1 and broken.count("failed") == 3
    assert len(policy_manifests(store)) == 1 and not list((store / "tmp").iterdir())  # no partial artifact
    monkeypatch.setattr(groups, "write_policy", real)
    resumed = run_sweep(load_sweep(tiny_workflow, MIXED), str(store), executor="serial", printer=lambda *a: None)
    assert resumed.ok and resumed.computed_stages().count("policy") == 3  # the published one is not retrained
    assert resumed.computed_stages().count("evaluate") == 3


def test_killed_group_worker_is_retried_and_matches_a_clean_run(tiny_workflow, tmp_path, monkeypatch):
    clean, faulty, markers = tmp_path / "clean", tmp_path / "faulty", tmp_path / "markers"
    markers.mkdir()
    overrides = ["methods=[]", "baselines=[gt, zero, avg]", "seeds=[0, 1]"]
    assert run_sweep(load_sweep(tiny_workflow, overrides), str(clean), executor="serial", printer=lambda *a: None).ok
    monkeypatch.setenv(FAULT_ENV, f"policy@write:{markers}")  # SIGKILL after the first member's files
    result = run_sweep(load_sweep(tiny_workflow, overrides), str(faulty), executor="ray", printer=lambda *a: None)
    assert (markers / "policy@write.fired").exists()
    assert result.ok, {k: o.error for k, o in result.outcomes.items() if o.error}
    assert all(m["group"]["members"] == 6 for m in policy_manifests(faulty).values())
    assert artifact_hashes(faulty) == artifact_hashes(clean)


def test_group_size_splits_a_tasks_policies_into_groups(tiny_workflow, store):
    sweep = load_sweep(tiny_workflow, ["methods=[]", "baselines=[gt, zero, avg]", "seeds=[0, 1]", "rl.updates=20",
                                       "rl.group_size=3"])
    assert run_sweep(sweep, str(store), executor="serial", printer=lambda *a: None, until="policy").ok
    assert sorted(m["group"]["members"] for m in policy_manifests(store).values()) == [3] * 6


def test_unstackable_algorithm_trains_one_at_a_time_with_a_notice(tiny_workflow, store):
    lines = []
    sweep = load_sweep(tiny_workflow, ["methods=[]", "baselines=[gt, zero]", "algorithms=[bcq]", "rl.updates=10"])
    result = run_sweep(sweep, str(store), executor="serial", printer=lines.append, until="policy")
    assert result.ok and result.computed_stages().count("policy") == 2
    assert [line for line in lines if "batched_policies" in line] == [
        "rl.batched_policies: 'bcq' cannot be stacked (stackable: awr, bc, iql); its policies train one at a time"]
    assert all("group" not in m for m in policy_manifests(store).values())


HOLDER = """
import sys, time
from pathlib import Path
from opal_pipeline.store.locks import claim_stage
store, key, flags = sys.argv[1], sys.argv[2], Path(sys.argv[3])
claim = claim_stage(store, "policy", key, lambda: False)
(flags / "held").write_text("1")
while not (flags / "go").exists():
    time.sleep(0.05)
claim.release()  # this driver gives up without publishing
"""


def test_a_member_another_driver_computes_does_not_hold_up_the_rest(tiny_workflow, store, tmp_path):
    import subprocess
    import sys
    import threading
    import time

    from opal_pipeline.orchestration.dag import build_dag
    from opal_pipeline.orchestration.groups import PolicyGroup, execute_group
    from opal_pipeline.store.artifact_store import ArtifactStore

    sweep = load_sweep(tiny_workflow, ["methods=[]", "baselines=[gt, zero, avg]", "rl.updates=20"])
    assert run_sweep(sweep, str(store), executor="serial", printer=lambda *a: None, until="dataset").ok
    policies = [n for n in build_dag(sweep).nodes.values() if n.stage == "policy"]
    flags = tmp_path / "flags"
    flags.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, str(store), policies[0].key, str(flags)])
    while not (flags / "held").exists():
        time.sleep(0.05)
    outcomes = []
    runner = threading.Thread(target=lambda: outcomes.extend(execute_group(str(store), PolicyGroup(tuple(policies), 1))))
    runner.start()
    artifacts = ArtifactStore(store)
    deadline = time.time() + 120
    while not all(artifacts.exists("policy", n.key) for n in policies[1:]) and time.time() < deadline:
        time.sleep(0.1)
    assert all(artifacts.exists("policy", n.key) for n in policies[1:])  # trained while the first was held
    assert runner.is_alive() and not artifacts.exists("policy", policies[0].key)  # now it waits for that one
    (flags / "go").write_text("1")
    holder.wait(timeout=30)
    runner.join(timeout=120)
    assert [o.status for o in outcomes] == ["computed"] * 3  # the holder gave up: this driver trained it
    assert artifacts.exists("policy", policies[0].key)
