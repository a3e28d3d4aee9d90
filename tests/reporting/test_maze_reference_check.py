"""scripts/maze_reference_check.py: the analysis behind docs/results/analysis/maze-env-reference.md."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "maze_reference_check.py"


@pytest.fixture(scope="module")
def check():
    spec = importlib.util.spec_from_file_location("maze_reference_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_our_maze_model_has_d4rls_physical_parameters(check):
    """The analysis says every parameter D4RL's point_maze sets matches ours; this keeps it true."""
    from opal_pipeline.data import maze2d

    for maze in ("umaze", "medium"):
        ours = check.model_parameters(maze2d.compiled_maze_model(maze2d.get_maze(maze).maze_map))
        for name, value in check.D4RL_MODEL.items():
            assert ours[name] == pytest.approx(value, rel=1e-5) if isinstance(value, float) else ours[name] == value, name


def test_variants_change_a_private_copy_only(check):
    from opal_pipeline.data import maze2d

    shared = maze2d.compiled_maze_model(maze2d.get_maze("umaze").maze_map)
    moved = check.variant_model("umaze", "D4RL ball offset")
    ball = int(np.argmax(moved.body_mass))
    assert moved.body_pos[ball][:2].tolist() == [0.2, -0.2]
    assert shared.body_pos[ball][:2].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="unknown variant"):
        check.variant_model("umaze", "heavier ball")


def test_the_controller_outscores_random_play(check):
    scores = check.measure("umaze", episodes=2)
    assert scores["controller dense"][0] > scores["random dense"][0]
    assert 0 <= scores["controller steps to goal"][0] <= 300
