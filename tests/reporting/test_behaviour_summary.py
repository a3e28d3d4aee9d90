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
