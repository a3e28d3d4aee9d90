"""Reward networks over states whose uncertainty is a matrix.

Every model exposes `predict_returns(snippets) -> (n_snippets, n_samples)`: the return of
each snippet under each posterior sample (ensemble member or dropout pass), so acquisition
never knows which model made it. Rewards are per state: r(s), shape (n_states, n_samples).
"""

from __future__ import annotations

from typing import Any, Protocol

import torch
from torch import nn

from opal_pipeline.preference.dropout_model import DropoutRewardNet
from opal_pipeline.preference.layers import linear_init


class RewardModel(Protocol):
    """What the active-learning loop, the reward stage and the relabel stage use of a reward
    model (both kinds below are torch modules that have it)."""

    n_samples: int

    def train(self, mode: bool = True) -> Any: ...

    def eval(self) -> Any: ...

    def member_rewards(self, states: torch.Tensor) -> torch.Tensor:
        """Training-mode rewards (M, B, ...) for member-stacked states (M, B, ..., D)."""

    def predict_rewards(self, states: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n_states, n_samples) rewards for states (n_states, D), no gradient."""

    def predict_returns(self, snippets: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """(n_snippets, n_samples) returns for snippets (n_snippets, L, D)."""

    def predict_pair_returns(self, snippets: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """((P, n_samples), (P, n_samples)) returns of both snippets of each pair; a dropout model
        may share one mask per pass between the two snippets of a pair."""

    def mean_reward(self, states: torch.Tensor) -> torch.Tensor:
        """(n_states,) the point estimate used to relabel the dataset."""


PER_MEMBER_MIN_ROWS = 2048
"""Rows per member from which training runs one GEMM per member instead of one batched GEMM
over all members (measured here: at 1,600 rows they tie; at 6,400 per-member is 1.13x faster).
Inference (``predict_rewards``) always runs per member, in chunks of ``chunk_states``."""


class EnsembleRewardNet(nn.Module):
    """M independent MLPs r_m(s) with stacked weights (M, in, out): one GEMM per member and layer
    for inference and large training batches, one batched matmul per layer for small ones.

    Each member is initialised from its own seed, as in the paper (different seeds suffice
    for a diverse ensemble). Inputs are standardised with the dataset's observation mean and
    std (buffers, saved with the weights).
    """

    def __init__(self, obs_dim: int, hidden_sizes: tuple[int, ...], members: int, seed: int,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None,
                 chunk_states: int = 2048):
        super().__init__()
        self.n_samples = members
        self.train_members = members
        self.chunk_states = chunk_states
        sizes = (obs_dim, *hidden_sizes, 1)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            stacked_w, stacked_b = [], []
            for member in range(members):
                gen = torch.Generator().manual_seed(seed * 1_000_003 + member * 101 + layer)
                w, b = linear_init(fan_in, fan_out, 1, gen)
                stacked_w.append(w)
                stacked_b.append(b)
            self.weights.append(nn.Parameter(torch.cat(stacked_w)))
            self.biases.append(nn.Parameter(torch.cat(stacked_b)))
        self.register_buffer("obs_mean", torch.zeros(obs_dim) if obs_mean is None else obs_mean.float())
        self.register_buffer("obs_std", torch.ones(obs_dim) if obs_std is None else obs_std.float().clamp_min(1e-6))

    def _forward_stacked(self, x: torch.Tensor) -> torch.Tensor:
        """x (M, B, D) or (B, D) -> rewards (M, B), for training batches.

        With at least PER_MEMBER_MIN_ROWS rows per member, each member's layers are their own
        GEMMs (``_forward_per_member``); with fewer (a few pairs per step, the default), each
        layer is one ``baddbmm`` over all members, which costs M times fewer kernel calls.
        States shared by every member (B, D) then go through the first layer as one GEMM
        against all members' weights side by side, (B, D) @ (D, M*H).  The two paths agree to
        float32 rounding, not bit for bit; which one runs depends only on the batch shape.
        """
        h = (x - self.obs_mean) / self.obs_std
        if h.shape[-2] >= PER_MEMBER_MIN_ROWS:
            return self._forward_per_member(h)
        w0, b0 = self.weights[0], self.biases[0]
        if h.dim() == 2:
            m, d, width = w0.shape
            h = (h @ w0.permute(1, 0, 2).reshape(d, m * width)).reshape(-1, m, width).transpose(0, 1) + b0
        else:
            h = torch.baddbmm(b0, h, w0)
        for w, b in zip(self.weights[1:], self.biases[1:]):
            h = torch.baddbmm(b, h.relu_(), w)
        return h.squeeze(-1)

    def _forward_per_member(self, h: torch.Tensor) -> torch.Tensor:
        """Standardised h (M, B, D) or shared (B, D) -> rewards (M, B), one GEMM per member and
        layer.  At a few thousand rows these reach ~0.9 of the matmul peak at 1 and 2 threads
        here, where one batched ``baddbmm`` per layer reaches 0.6-0.7 (benchmarks/bench_reward.py)."""
        rewards = []
        for k in range(self.weights[0].shape[0]):
            x = h if h.dim() == 2 else h[k]
            x = torch.addmm(self.biases[0][k], x, self.weights[0][k])
            for w, b in zip(self.weights[1:], self.biases[1:]):
                x = torch.addmm(b[k], x.relu_(), w[k])
            rewards.append(x.squeeze(-1))
        return torch.stack(rewards)

    def member_rewards(self, states: torch.Tensor) -> torch.Tensor:
        """states (M, B, L, D) -> rewards (M, B, L), with gradient."""
        m, b, length, d = states.shape
        return self._forward_stacked(states.reshape(m, b * length, d)).reshape(m, b, length)

    @torch.no_grad()
    def predict_rewards(self, states: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """states (n, D) -> (n, M), in chunks so memory stays bounded."""
        out = [self._forward_per_member((chunk - self.obs_mean) / self.obs_std).T
               for chunk in states.split(self.chunk_states)]
        return torch.cat(out)

    @torch.no_grad()
    def predict_returns(self, snippets: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """snippets (S, L, D) -> (S, M) summed rewards."""
        s, length, d = snippets.shape
        return self.predict_rewards(snippets.reshape(s * length, d)).reshape(s, length, -1).sum(1)

    @torch.no_grad()
    def predict_pair_returns(self, snippets: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(P, M) returns of the left and right snippets of pairs (left, right: (P,) rows of snippets)."""
        returns = self.predict_returns(snippets)
        return returns[left], returns[right]

    @torch.no_grad()
    def mean_reward(self, states: torch.Tensor) -> torch.Tensor:
        """states (n, D) -> (n,) ensemble mean."""
        return self.predict_rewards(states).mean(1)


def make_reward_model(kind: str, obs_dim: int, hidden_sizes: tuple[int, ...], members: int, dropout: float,
                      dropout_passes: int, seed: int, obs_mean: torch.Tensor, obs_std: torch.Tensor,
                      dropout_mask: str = "per_state", dropout_output: str = "linear",
                      init_draw: int = 0) -> RewardModel:
    """The reward model a query method names: `ensemble` (M members) or `dropout` (1 net, MC passes;
    `dropout_output` its head, linear or relu; `init_draw` which draw of its initial weights)."""
    if kind == "ensemble":
        return EnsembleRewardNet(obs_dim, hidden_sizes, members, seed, obs_mean, obs_std)
    if kind == "dropout":
        return DropoutRewardNet(obs_dim, hidden_sizes, dropout, dropout_passes, seed, obs_mean, obs_std,
                                mask_mode=dropout_mask, output=dropout_output, init_draw=init_draw)
    raise ValueError(f"unknown reward model '{kind}'; expected one of ['ensemble', 'dropout']")
