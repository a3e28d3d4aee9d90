"""Building blocks of the offline RL algorithms, all seeded from a torch.Generator.

* ``EnsembleMLP``: E independent ReLU MLPs run as one stack of batched matmuls
  (``torch.baddbmm``), so twin critics or a Q ensemble cost one kernel per layer, not E.
* ``TanhGaussianActor``: SAC's squashed Gaussian (state-dependent std, tanh Jacobian in the
  log-density), with cheap multi-sample draws that run the MLP once per state.
* ``VAE``: the state-conditioned action VAE of BCQ and BEAR.
* ``linear``, ``mlp``, ``mlp_inference``, ``ObsNormalizer``, ``GaussianPolicy``,
  ``deterministic_act``: the plain networks of AWR, BC and IQL (each layer created with
  ``torch.nn.utils.skip_init`` and given PyTorch's default ``nn.Linear`` initialisation drawn
  from the caller's generator, so building a network never touches the global RNG).
* ``polyak``, ``frozen_copy``, ``hidden_sizes_ok``.

Training-time sampling noise (policy samples, random actions, VAE latents) is drawn from a
``torch.Generator`` the algorithm owns; its state is part of ``state_dict`` so a loaded
algorithm continues exactly.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


LOG_2 = math.log(2.0)
LOG_2PI = math.log(2.0 * math.pi)
ACT_SEED = 0
"""Seed of the generator that sampling-based ``act`` (BCQ, BEAR) draws from on every call."""
CHUNK_ROWS = 2048
"""Row-chunk size of large forward passes (EnsembleMLP, ``in_chunks``)."""


def hidden_sizes_ok(owner: str, **fields: Sequence[int]) -> None:
    """ValueError naming the first field that is not a tuple of positive ints."""
    for name, sizes in fields.items():
        if not isinstance(sizes, tuple) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in sizes
        ):
            raise ValueError(f"{owner}: '{name}' must be a tuple of positive ints (got {sizes!r})")


# ---------------------------------------------------------------- plain networks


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


def xavier_linear(
    in_dim: int, out_dim: int, generator: torch.Generator, bound: float | None = None
) -> nn.Linear:
    """nn.Linear with TensorFlow's ``tf.layers.dense`` init as Peng's AWR code uses it: weights
    Glorot-uniform (or U(-bound, bound) when `bound` is given), biases zero."""
    layer = torch.nn.utils.skip_init(nn.Linear, in_dim, out_dim)
    with torch.no_grad():
        if bound is None:
            nn.init.xavier_uniform_(layer.weight, generator=generator)
        else:
            nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
        layer.bias.zero_()
    return layer


INITS = ("torch", "xavier")


def mlp(
    in_dim: int,
    hidden_sizes: Sequence[int],
    out_dim: int,
    generator: torch.Generator,
    output_scale: float = 1.0,
    init: str = "torch",
    output_bound: float | None = None,
) -> nn.Sequential:
    """ReLU MLP mapping (B, in_dim) to (B, out_dim).

    init "torch": PyTorch's nn.Linear default, the last layer's draw times `output_scale`;
    "xavier": Glorot-uniform weights and zero biases everywhere (Peng's AWR), the last layer's
    weights U(-output_bound, output_bound) when `output_bound` is given.
    """
    if init not in INITS:
        raise ValueError(f"mlp: init must be one of {INITS} (got {init!r})")
    layers: list[nn.Module] = []
    width = in_dim
    for size in hidden_sizes:
        hidden = linear(width, size, generator) if init == "torch" else xavier_linear(width, size, generator)
        layers += [hidden, nn.ReLU(inplace=True)]  # same floats, no copy
        width = size
    if init == "torch":
        layers.append(linear(width, out_dim, generator, scale=output_scale))
    else:
        layers.append(xavier_linear(width, out_dim, generator, bound=output_bound))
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
    std is floored at `std_floor` (1e-3; Peng's AWR code: 0.01) so constant features do not
    explode.
    """

    def __init__(self, obs_dim: int, std_floor: float = 1e-3) -> None:
        super().__init__()
        self.std_floor = std_floor
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, observations: torch.Tensor) -> None:
        """Set mean/std from (N, D) observations (float64 accumulation)."""
        x = observations.double()
        self.mean.copy_(x.mean(dim=0).float())
        self.std.copy_(x.std(dim=0, correction=0).clamp_min(self.std_floor).float())
        self.fitted.fill_(True)

    def fit_once(self, observations: torch.Tensor, enabled: bool) -> None:
        """Fit on the first call when `enabled`; later calls (and loaded states) keep the statistics."""
        if enabled and not bool(self.fitted):
            self.fit(observations)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return (observations - self.mean) / self.std


class GaussianPolicy(nn.Module):
    """pi(a|s) = Normal(m(s), std) per action dimension, actions in [-1, 1].

    m(s) = tanh(MLP(s)) when `squash` (the mean lies in [-1, 1]); the density is a plain
    Gaussian around it (no tanh Jacobian), so dataset actions at exactly +-1 have a finite
    log-prob. ``squash=False`` is Peng's AWR: a linear mean, kept near [-1, 1] by an action-bound
    penalty in the loss. The std is state-independent: fixed at ``action_std`` (Peng et al.
    2019 use 0.2) or a learned per-dimension parameter initialised there (``learn_std``),
    clamped to [exp(-5), exp(1)]. `output_scale` and `init` are those of ``mlp``; with init
    "xavier" the output layer's weights are U(-output_scale, output_scale) (Peng's code).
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
        squash: bool = True,
        init: str = "torch",
    ) -> None:
        super().__init__()
        self.squash = squash
        self.net = mlp(obs_dim, hidden_sizes, act_dim, generator, output_scale=output_scale,
                       init=init, output_bound=output_scale if init == "xavier" else None)
        log_std = torch.full((act_dim,), math.log(action_std))
        if learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, D) normalised observations -> (B, A) mean action (in [-1, 1] when squashed)."""
        out = self.net(obs)
        return torch.tanh(out) if self.squash else out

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


# ---------------------------------------------------------------- ensembles of MLPs


class EnsembleMLP(nn.Module):
    """E ReLU MLPs (in_dim -> hidden... -> out_dim) with stacked weights (E, fan_in, fan_out).

    ``forward`` takes (B, in_dim), shared by all members, or (E, B, in_dim), and returns
    (E, B, out_dim). Each member gets PyTorch's default nn.Linear initialisation
    (U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases) drawn from `generator`.
    """

    def __init__(
        self, n_members: int, in_dim: int, hidden_sizes: Sequence[int], out_dim: int,
        generator: torch.Generator,
    ) -> None:
        super().__init__()
        self.n_members = n_members
        widths = [in_dim, *hidden_sizes, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(widths[:-1], widths[1:]):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(n_members, fan_in, fan_out).uniform_(-bound, bound, generator=generator)
            b = torch.empty(n_members, 1, fan_out).uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor, detach_params: bool = False) -> torch.Tensor:
        """(B, in) or (E, B, in) -> (E, B, out). `detach_params`: gradients reach x only.

        More than ``CHUNK_ROWS`` rows run in chunks of that many (cache-sized matmuls: ~15%
        faster on CPU for CQL's 8k-row critic passes).
        """
        if x.dim() == 2:
            x = x.expand(self.n_members, *x.shape)
        if x.shape[1] > CHUNK_ROWS:
            size = math.ceil(x.shape[1] / math.ceil(x.shape[1] / CHUNK_ROWS))  # even chunks
            return torch.cat([self._forward(c, detach_params) for c in x.split(size, dim=1)], dim=1)
        return self._forward(x, detach_params)

    def _forward(self, x: torch.Tensor, detach_params: bool) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if detach_params:
                w, b = w.detach(), b.detach()
            if i == last and w.shape[-1] == 1:
                # A scalar head as multiply-and-sum: ~2.5x faster than a (fan_in x 1) bmm.
                return (x * w.transpose(1, 2)).sum(dim=-1, keepdim=True) + b
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = x.relu_()  # in place: baddbmm's backward does not need its output
        return x


class QEnsemble(nn.Module):
    """E critics Q_e(s, a): (B, D) obs and (B, A) actions -> (E, B) values."""

    def __init__(
        self, n_members: int, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int],
        generator: torch.Generator,
    ) -> None:
        super().__init__()
        self.net = EnsembleMLP(n_members, obs_dim + act_dim, hidden_sizes, 1, generator)

    def forward(
        self, obs: torch.Tensor, actions: torch.Tensor, detach_params: bool = False
    ) -> torch.Tensor:
        return self.net(torch.cat([obs, actions], dim=-1), detach_params).squeeze(-1)


def soft_clipped_backup(q: torch.Tensor, lam: float, n: int) -> torch.Tensor:
    """(B,) max over n samples of lam min_e Q_e + (1 - lam) max_e Q_e; q (E, B n), rows grouped by state."""
    soft = lam * q.min(dim=0).values + (1.0 - lam) * q.max(dim=0).values
    return soft.view(-1, n).max(dim=1).values


def critic_td_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum over critics of E[(Q_e(s, a) - y)^2]; q (E, B), target (B,)."""
    return (q - target).square().mean(dim=1).sum()


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, for all parameters at once."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


def frozen_copy(module: nn.Module) -> nn.Module:
    """A deep copy of `module` whose parameters never require gradients (a target network)."""
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


# ---------------------------------------------------------------- actors


class TanhGaussianActor(nn.Module):
    """pi(a|s) = tanh(N(mu(s), sigma(s)^2)) per action dimension (SAC / CQL / BEAR actor).

    One MLP outputs (mu, log sigma); log sigma is clamped to ``log_std_bounds``. The log-density
    includes the tanh Jacobian, computed stably as 2 (log 2 - u - softplus(-2u)).
    """

    def __init__(
        self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], generator: torch.Generator,
        log_std_bounds: tuple[float, float] = (-20.0, 2.0),
    ) -> None:
        super().__init__()
        self.act_dim = act_dim
        self.log_std_min, self.log_std_max = log_std_bounds
        self.net = mlp(obs_dim, hidden_sizes, 2 * act_dim, generator, output_scale=0.01)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, D) obs -> (mu (B, A), log sigma (B, A))."""
        mu, log_std = self.net(obs).split(self.act_dim, dim=-1)
        return mu, log_std.clamp(self.log_std_min, self.log_std_max)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, D) -> (B, A) tanh(mu(s)) in [-1, 1]."""
        return torch.tanh(self(obs)[0])

    @staticmethod
    def sample_from(
        mu: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator, n: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reparameterised draws from (mu, log sigma) of shape (B, A).

        Returns (actions, log pi (.,), pre-tanh u) with shapes (B, A), (B,), (B, A) when n is
        None, else (B, n, A), (B, n), (B, n, A): n draws per state without rerunning the MLP.
        """
        if n is not None:
            mu, log_std = mu.unsqueeze(1), log_std.unsqueeze(1)
            shape = (mu.shape[0], n, mu.shape[-1])
        else:
            shape = mu.shape
        eps = torch.randn(shape, generator=generator)
        u = mu + eps * log_std.exp()
        logp = (-0.5 * eps.square() - log_std - 0.5 * LOG_2PI
                - 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))).sum(dim=-1)
        return torch.tanh(u), logp, u

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        """(B,) log pi(a|s) of given (B, A) actions, clipped to (-1 + eps, 1 - eps) first."""
        mu, log_std = self(obs)
        u = torch.atanh(actions.clamp(-1.0 + eps, 1.0 - eps))
        z = (u - mu) * torch.exp(-log_std)
        return (-0.5 * z.square() - log_std - 0.5 * LOG_2PI
                - 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))).sum(dim=-1)


# ---------------------------------------------------------------- generative model


class VAE(nn.Module):
    """Conditional VAE of behaviour actions (Fujimoto et al. 2019; Kumar et al. 2019).

    Encoder (s, a) -> (mean, log std) of z (latent_dim), log std clamped to [-4, 15]; decoder
    (s, z) -> a = tanh(raw). Decoding without a latent draws z ~ N(0, 1) clipped to
    [-0.5, 0.5], as in BCQ.
    """

    def __init__(
        self, obs_dim: int, act_dim: int, latent_dim: int, hidden_sizes: Sequence[int],
        generator: torch.Generator,
    ) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.encoder = mlp(obs_dim + act_dim, hidden_sizes, 2 * latent_dim, generator)
        self.decoder = mlp(obs_dim + latent_dim, hidden_sizes, act_dim, generator)

    def loss(
        self, obs: torch.Tensor, actions: torch.Tensor, kl_weight: float, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(recon + kl_weight * KL, recon MSE, KL) for (B, D) obs and (B, A) actions."""
        encoded = self.encoder(torch.cat([obs, actions], dim=-1))
        mean, log_std = encoded.split(self.latent_dim, dim=-1)
        log_std = log_std.clamp(-4.0, 15.0)
        std = log_std.exp()
        z = mean + std * torch.randn(mean.shape, generator=generator)
        recon = torch.tanh(self.decoder(torch.cat([obs, z], dim=-1)))
        recon_loss = (recon - actions).square().mean()
        kl = -0.5 * (1.0 + 2.0 * log_std - mean.square() - std.square()).mean()
        return recon_loss + kl_weight * kl, recon_loss, kl

    def decode_raw(self, obs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """(B, D) obs -> (B, A) pre-tanh actions for z ~ clip(N(0, 1), -0.5, 0.5)."""
        z = torch.randn((obs.shape[0], self.latent_dim), generator=generator).clamp(-0.5, 0.5)
        return self.decoder(torch.cat([obs, z], dim=-1))

    def decode(self, obs: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """(B, D) obs -> (B, A) actions in [-1, 1] (see ``decode_raw``)."""
        return torch.tanh(self.decode_raw(obs, generator))


class Scalar(nn.Module):
    """One learnable scalar (a log temperature or log Lagrange multiplier), as a module."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = nn.Parameter(torch.tensor(float(value)))

    def forward(self) -> torch.Tensor:
        return self.value


def in_chunks(fn, *tensors: torch.Tensor, rows: int = CHUNK_ROWS) -> torch.Tensor:
    """fn(*chunks) over row chunks of `tensors` (same first dim), concatenated along dim 0.

    For big no-grad forward passes (e.g. a VAE decoding n proposals per next state), where
    cache-sized matmuls are faster on CPU than one large one.
    """
    n = tensors[0].shape[0]
    if n <= rows:
        return fn(*tensors)
    size = math.ceil(n / math.ceil(n / rows))  # even chunks
    return torch.cat([fn(*chunk) for chunk in zip(*(t.split(size) for t in tensors))], dim=0)


def repeat_rows(x: torch.Tensor, n: int) -> torch.Tensor:
    """(B, k) -> (B * n, k), each row repeated n times consecutively (row b*n + j = x[b])."""
    return x.unsqueeze(1).expand(x.shape[0], n, x.shape[1]).reshape(x.shape[0] * n, x.shape[1])


def observations_tensor(observations, obs_dim: int, owner: str) -> torch.Tensor:
    """(B, obs_dim) float32 tensor from array-like observations; ValueError naming `owner`.act."""
    obs = np.asarray(observations, dtype=np.float32)
    if obs.ndim != 2 or obs.shape[1] != obs_dim:
        raise ValueError(
            f"{owner}.act: observations have shape {obs.shape}; expected (B, {obs_dim})"
        )
    return torch.from_numpy(obs)


def act_generator() -> torch.Generator:
    """A fresh generator with a fixed seed, so sampling-based ``act`` is a pure function."""
    return torch.Generator().manual_seed(ACT_SEED)

