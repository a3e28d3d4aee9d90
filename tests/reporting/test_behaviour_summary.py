"""docs/behaviour/README.md is generated from the shipped behaviour levels, never typed."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from opal_pipeline.data import behaviour_library as lib
from opal_pipeline.data.d4rl_recipes import BEHAVIOUR_ENVS
from opal_pipeline.reporting.behaviour_summary import PAGE, behaviour_summary

ROOT = Path(__file__).resolve().parents[2]


def test_the_committed_page_is_what_the_shipped_files_make():
    assert (ROOT / PAGE).read_text() == behaviour_summary(), (
        "docs/behaviour/README.md is stale: run `opal-pipe results behaviour`")


def test_every_env_has_a_row_and_every_shipped_level_its_numbers():
    page = behaviour_summary()
    for env, spec in BEHAVIOUR_ENVS.items():
        assert f"| {spec.env_id} |" in page
        for name, level in lib.read_provenance(lib.shipped_folder(env)).get("levels", {}).items():
            assert f"| {name} | {level['step']:,} | {level['checkpoint_eval_return']:.1f} |" in page


def test_the_cli_writes_the_page(tmp_path):
    from opal_pipeline.cli import app

    out = tmp_path / "behaviour.md"
    result = CliRunner().invoke(app, ["results", "behaviour", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_text() == behaviour_summary()


def test_a_level_added_from_another_run_shows_that_runs_steps_and_a_note(tmp_path, monkeypatch):
    """stages/behaviour.add_levels: the added level's row counts its own run's steps and wall
    time, and its note names that run's command, machine and stage key."""
    import json

    folder = tmp_path / "hopper"
    folder.mkdir()
    run = {"steps": 1_000_000, "finished": True, "training_wall_s": 36_000.0, "train_command": "train B",
           "cpu": "CPU B x2", "seconds_per_step": 0.036, "stage_key": "b" * 64,
           "expert_source": "this run's expert: the best of its last 10 checkpoints"}
    provenance = {"expert_return_used": 3000.0, "expert_source": "a paper", "steps": 50_000, "finished": False,
                  "training_wall_s": 600.0, "train_command": "train A", "cpu": "CPU A x2",
                  "seconds_per_step": 0.012, "stage_key": "a" * 64,
                  "levels": {"expert": {"step": 990_000, "checkpoint_eval_return": 3100.0, "eval_return": 2900.0,
                                        "eval_return_std": 50.0, "in_band": None, "band": None, "run": run}}}
    (folder / "provenance.json").write_text(json.dumps(provenance))
    monkeypatch.setattr(lib, "SHIPPED", tmp_path)
    page = behaviour_summary()
    assert "| Hopper-v5 | 1,000,000 steps | 600.0 min | expert | 990,000 | 3100.0 | 2900.0 ± 50.0 | 96.7% |" in page
    note = next(line for line in page.splitlines() if line.startswith("- **Hopper-v5, expert**"))
    assert "`train B`" in note and "CPU B x2" in note and "`bbbbbbbbbbbb`" in note and "36.0 s per 1,000" in note
    assert "| HalfCheetah-v5 | not trained |" in page

