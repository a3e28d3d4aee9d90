"""Ray workers SIGKILLed mid-stage (also mid-write): the sweep completes, and every artifact
is bit-identical to a clean run's, so no half-written file was ever taken as done."""

import json

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.orchestration.faults import FAULT_ENV
from opal_pipeline.orchestration.sweep_runner import run_sweep

pytestmark = pytest.mark.slow


def artifact_hashes(store):
    hashes = {}
    for manifest in (store / "artifacts").glob("*/*/manifest.json"):
        files = json.loads(manifest.read_text())["files"]
        hashes[manifest.parent.name] = {name: meta["sha256"] for name, meta in files.items()}
    return hashes


def test_killed_workers_are_retried_and_artifacts_match_a_clean_run(tiny_workflow, tmp_path, monkeypatch):
    clean, faulty, markers = tmp_path / "clean", tmp_path / "faulty", tmp_path / "markers"
    markers.mkdir()
    sweep = load_sweep(tiny_workflow)
    assert run_sweep(sweep, str(clean), executor="serial", printer=lambda *a: None).ok

    monkeypatch.setenv(FAULT_ENV, f"reward@write,policy@start,evaluate@write,relabel@start:{markers}")
    result = run_sweep(sweep, str(faulty), executor="ray", printer=lambda *a: None)
    assert sorted(p.name for p in markers.iterdir()) == [
        "evaluate@write.fired", "policy@start.fired", "relabel@start.fired", "reward@write.fired"]
    assert result.ok, {k: o.error for k, o in result.outcomes.items() if o.error}
    assert artifact_hashes(faulty) == artifact_hashes(clean)
