"""The learned reward model as one self-contained TorchScript file.

``write_reward_model(model, spec, out)`` traces ``model.mean_reward`` (the point estimate the
relabel stage writes) into a TorchScript module and saves it with its spec as the extra file
``opal_reward.json``.  The file loads in plain torch, without opal-pipe::

    import json, torch
    files = {"opal_reward.json": ""}
    reward = torch.jit.load("reward.pt", _extra_files=files)
    spec = json.loads(files["opal_reward.json"])
    r = reward(next_observations)       # (B, D) float32 -> (B,) float32

Input: ``next_observations`` (B, D) float32, the state s_{t+1} each transition reaches (the
reward of transition t is r(s_{t+1}), as in training); the observation standardisation is
inside the module.  Output: (B,) float32, unnormalised (the RL stage z-scores it when
``rl.normalize_reward`` is set).  ``spec`` records obs_dim, the model kind and what made it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from opal_pipeline.store.atomic import atomic_output

SPEC_NAME = "opal_reward.json"
FORMAT_VERSION = 1


class _MeanReward(torch.nn.Module):
    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, next_observations: torch.Tensor) -> torch.Tensor:
        return self.model.mean_reward(next_observations)


def write_reward_model(model: torch.nn.Module, spec: dict[str, Any], out: Path) -> None:
    """Trace `model`'s mean reward (see the module docstring) and save it atomically to `out`."""
    model.eval().requires_grad_(False)  # outputs are plain tensors: `.numpy()` works on them
    model.chunk_states = 2 ** 62  # one chunk, whatever the batch: the traced graph has no split
    example = torch.zeros(3, int(spec["obs_dim"]))
    with torch.no_grad():
        traced = torch.jit.trace(_MeanReward(model), example, check_trace=False)
    full_spec = {"format": "opal-pipe reward model", "format_version": FORMAT_VERSION,
                 "input": "next_observations (B, obs_dim) float32: the state s_{t+1} of each transition",
                 "output": "(B,) float32 learned reward of each transition (unnormalised)", **spec}
    with atomic_output(out) as tmp:
        torch.jit.save(traced, str(tmp), _extra_files={SPEC_NAME: json.dumps(full_spec, sort_keys=True)})
