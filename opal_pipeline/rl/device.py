"""Run an offline RL algorithm on a GPU when the stage was given one, on the CPU otherwise.

An algorithm opts in with ``DEVICES = ("cpu", "cuda")`` (AWR and BC do). It is always built on
the CPU — so its initial weights come from the same CPU generator draws on either device —
and then moved with `to_device`. The trainer draws minibatch indices on the CPU from the same
generator and moves each batch, so the sequence of minibatches is identical on both devices.

CPU results are bit-identical to a run without this module (nothing is moved). CUDA results
differ by float32 rounding (cuBLAS summation order, fused kernels): expect weights and losses
to agree with the CPU's to about 1e-4 relative after a few thousand updates, and evaluation
returns — a deterministic policy in a deterministic environment — to agree to ~1e-3 relative
unless a near-tie in an action flips a trajectory (AWR's policies are smooth; we state 1%
of the return span as the tolerance a check should use). The stage key does not include the
device (as it does not include thread counts); the manifest records which one ran.
"""

from __future__ import annotations

import os

import torch


def pick_device(wants_gpu: bool) -> str:
    """"cuda" if the stage can use a GPU, one is visible (Ray sets CUDA_VISIBLE_DEVICES to the
    GPUs it granted, none for a task that asked for none) and OPAL_DEVICE is not "cpu"."""
    if not wants_gpu or os.environ.get("OPAL_DEVICE", "auto") == "cpu":
        return "cpu"
    return "cuda" if torch.cuda.is_available() else "cpu"


def supports(algo: object, device: str) -> bool:
    return torch.device(device).type in getattr(algo, "DEVICES", ("cpu",))


def to_device(algo: object, device: str) -> str:
    """Move `algo`'s modules (and optimiser state) to `device` if it supports it; returns the
    device it now runs on."""
    if torch.device(device).type == "cpu" or not supports(algo, device):
        return "cpu"
    target = torch.device(device)
    for value in vars(algo).values():
        optimizers = list(value.values()) if isinstance(value, dict) else [value]  # AWR: a dict
        if isinstance(value, torch.nn.Module):
            value.to(target)  # parameters keep their identity: optimisers still hold them
        for optimizer in optimizers:
            if isinstance(optimizer, torch.optim.Optimizer):
                for state in optimizer.state.values():
                    for name, tensor in state.items():
                        if torch.is_tensor(tensor):
                            state[name] = tensor.to(target)
    algo.device = target
    return str(target)
