"""Small networks shared by the offline RL algorithms, initialised from a torch.Generator.

Every layer is created with ``torch.nn.utils.skip_init`` and then given PyTorch's default
``nn.Linear`` initialisation drawn from the caller's generator, so building a network never
touches (or depends on) the global RNG.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


def linear(in_dim: int, out_dim: int, generator: torch.Generator, scale: float = 1.0) -> nn.Linear:
    """nn.Linear(in_dim, out_dim) with the default init from `generator`, weights times `scale`."""
    layer = torch.nn.utils.skip_init(nn.Linear, in_dim, out_dim)
    with torch.no_grad():
        nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
        layer.weight.mul_(scale)
        bound = 1.0 / math.sqrt(in_dim) if in_dim > 0 else 0.0
        nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
        layer.bias.mul_(scale)
    return layer


def mlp(
    in_dim: int,
    hidden_sizes: Sequence[int],
    out_dim: int,
    generator: torch.Generator,
    output_scale: float = 1.0,
) -> nn.Sequential:
    """ReLU MLP mapping (B, in_dim) to (B, out_dim); the last layer's init is scaled by output_scale."""
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden_sizes:
        layers += [linear(width, size, generator), nn.ReLU(inplace=True)]  # same floats, no copy
        width = size
    layers.append(linear(width, out_dim, generator, scale=output_scale))
    return nn.Sequential(*layers)


@torch.inference_mode()
def mlp_inference(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` for an ``mlp`` (Linear and ReLU layers), (B, in_dim) -> (B, out_dim), without
    autograd: each Linear one ``addmm``, each ReLU in place on its output. The same floats as
    ``net(x)``; 1.1-1.2x faster over a whole dataset in small chunks (AWR's refresh)."""
    for layer in net:
        if isinstance(layer, nn.Linear):
            x = torch.addmm(layer.bias, x, layer.weight.T)
        elif isinstance(layer, nn.ReLU):
            x = x.relu_()
        else:
            raise TypeError(f"mlp_inference: unsupported layer {type(layer).__name__}")
    return x


class ObsNormalizer(nn.Module):
    """(B, D) -> (B, D) standardisation with dataset statistics stored as buffers.

    Identity until ``fit`` runs (``fitted`` is a buffer, so a loaded state keeps it). The
    std is floored at 1e-3 so constant features do not explode.
    """

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, observations: torch.Tensor) -> None:
        """Set mean/std from (N, D) observations (float64 accumulation)."""
        x = observations.double()
        self.mean.copy_(x.mean(dim=0).float())
        self.std.copy_(x.std(dim=0, correction=0).clamp_min(1e-3).float())
        self.fitted.fill_(True)

    def fit_once(self, observations: torch.Tensor, enabled: bool) -> None:
        """Fit on the first call when `enabled`; later calls (and loaded states) keep the statistics."""
        if enabled and not bool(self.fitted):
            self.fit(observations)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return (observations - self.mean) / self.std


class GaussianPolicy(nn.Module):
    """pi(a|s) = Normal(tanh(MLP(s)), std) per action dimension, actions in [-1, 1].

    The mean is squashed with tanh so it lies in [-1, 1]; the density is a plain Gaussian
    around it (no tanh Jacobian), so dataset actions at exactly +-1 have a finite log-prob.
    The std is state-independent: fixed at ``action_std`` (Peng et al. 2019 use 0.2) or a
    learned per-dimension parameter initialised there (``learn_std``), clamped to
    [exp(-5), exp(1)].
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden_sizes: Sequence[int],
        action_std: float,
        learn_std: bool,
        generator: torch.Generator,
        output_scale: float = 0.01,
    ) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden_sizes, act_dim, generator, output_scale=output_scale)
        log_std = torch.full((act_dim,), math.log(action_std))
        if learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, D) normalised observations -> (B, A) mean action in [-1, 1]."""
        return torch.tanh(self.net(obs))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(log pi(a|s) of shape (B,), mean action (B, A)) for (B, D) obs and (B, A) actions."""
        mean = self.mean(obs)
        log_std = self.log_std.clamp(-5.0, 1.0)
        z = (actions - mean) * torch.exp(-log_std)
        logp = (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(dim=-1)
        return logp, mean


@torch.inference_mode()
def deterministic_act(
    policy: GaussianPolicy, obs_norm: ObsNormalizer, observations: np.ndarray, obs_dim: int, owner: str
) -> np.ndarray:
    """Mean actions (B, A) float32 numpy in [-1, 1] for (B, D) numpy observations."""
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise ValueError(f"{owner}.act: observations have shape {obs.shape}; expected (B, {obs_dim})")
    x = torch.from_numpy(obs)
    device = obs_norm.mean.device
    if device.type != "cpu":
        x = x.to(device)
    mean = policy.mean(obs_norm(x))
    return mean.clamp(-1.0, 1.0).cpu().numpy().astype(np.float32, copy=False)
