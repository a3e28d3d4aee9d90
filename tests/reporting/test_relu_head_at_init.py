"""scripts/relu_head_at_init.py: the analysis of dead ReLU heads rests on seed 2's initial
maze-sized network giving 0 on every standardised state (and seed 0's on none)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from opal_pipeline.config.workflow import load_sweep

ROOT = Path(__file__).resolve().parents[2]


def test_seed_2s_initial_relu_head_is_dead_on_maze_sized_states():
    spec = importlib.util.spec_from_file_location("at_init", ROOT / "scripts" / "relu_head_at_init.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    reward = load_sweep(ROOT / "workflows" / "table2-umaze.yaml", []).experiments()[0].settings.reward
    states = torch.randn(2000, 4, generator=torch.Generator().manual_seed(0))
    assert script.zero_share_at_init(4, 2, reward, states) == 1.0
    assert script.zero_share_at_init(4, 0, reward, states) == 0.0
