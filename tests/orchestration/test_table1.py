"""A small Table 1 sweep end to end, and the paired design it relies on."""

import json
from pathlib import Path

import pytest

from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.evaluation.summary import degradation
from opal_pipeline.orchestration.sweep_runner import run_sweep

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def test_tiny_table1_runs_and_bc_ignores_the_reward(store):
    result = run_sweep(load_sweep(ROOT / "workflows/tiny_table1.yaml"), str(store), executor="serial",
                       printer=lambda *a: None)
    assert result.ok
    assert "| maze2d-umaze (awr) |" in result.degradation_table
    assert "| maze2d-umaze (bc) |" in result.degradation_table
    # BC never reads the reward and every variant starts from the same seed: identical policies.
    bc = [json.loads((store / "artifacts/policy" / k / "manifest.json").read_text())
          for k, n in result.dag.nodes.items() if n.stage == "policy" and n.params.algorithm == "bc"]
    assert len(bc) == 3 and len({m["files"]["policy.safetensors"]["sha256"] for m in bc}) == 1


def test_degradation_formula():
    # the paper's maze2d-umaze row: GT 104.4, avg 56.5, zero 55.0, random 49.5 -> 45.9 %
    assert degradation(104.4, 56.5, 55.0, 49.5) == pytest.approx(45.9, abs=0.05)
    assert degradation(123.3, 129.8, 29.1, 18.3) == 0.0  # hopper-random: avg beats GT
