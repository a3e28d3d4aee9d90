"""MC-dropout reward network: one MLP, dropout on its last hidden layer (Gal & Ghahramani).

At query time the network up to the dropout layer is computed once per state, and only
the masked last layer is repeated for each of the `passes` stochastic samples.
"""

from __future__ import annotations

import torch
from torch import nn


class DropoutRewardNet(nn.Module):
    """r(s) with dropout p on the last hidden layer; `n_samples` = MC passes at query time."""

    train_members = 1

    def __init__(self, obs_dim: int, hidden_sizes: tuple[int, ...], dropout: float, passes: int, seed: int,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None,
                 chunk_states: int = 4096):
        super().__init__()
        self.n_samples = passes
        self.p = dropout
        self.chunk_states = chunk_states
        generator_state = torch.random.get_rng_state()
        torch.manual_seed(seed)  # nn.Linear draws from the global generator; restore it after
        try:
            sizes = (obs_dim, *hidden_sizes)
            self.trunk = nn.Sequential(*[m for a, b in zip(sizes[:-1], sizes[1:]) for m in (nn.Linear(a, b), nn.ReLU())])
            self.head = nn.Linear(sizes[-1], 1)
        finally:
            torch.random.set_rng_state(generator_state)
        self.train_generator = torch.Generator().manual_seed(seed + 7919)
        self.register_buffer("obs_mean", torch.zeros(obs_dim) if obs_mean is None else obs_mean.float())
        self.register_buffer("obs_std", torch.ones(obs_dim) if obs_std is None else obs_std.float().clamp_min(1e-6))

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk((x - self.obs_mean) / self.obs_std)

    def member_rewards(self, states: torch.Tensor) -> torch.Tensor:
        """states (1, B, L, D) -> (1, B, L) with a fresh dropout mask per state, with gradient."""
        h = self._features(states)
        keep = torch.rand(h.shape, generator=self.train_generator) >= self.p
        h = h * keep / (1.0 - self.p)
        return self.head(h).squeeze(-1)

    @torch.no_grad()
    def predict_rewards(self, states: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """states (n, D) -> (n, passes): the trunk once, the masked head `passes` times."""
        generator = generator or torch.Generator().manual_seed(0)
        w = self.head.weight.reshape(-1)  # (H,)
        out = []
        for chunk in states.split(self.chunk_states):
            hw = self._features(chunk) * w / (1.0 - self.p)  # (n, H)
            keep = self._keep_masks(chunk.shape[0], hw.shape[1], generator)
            out.append(torch.bmm(keep.to(hw.dtype), hw.unsqueeze(-1)).squeeze(-1) + self.head.bias)
        return torch.cat(out)

    def _keep_masks(self, n: int, width: int, generator: torch.Generator) -> torch.Tensor:
        """(n, passes, width) bool, each True with probability 1 - p, independent.

        Drawn as 16-bit uniforms, four from each 64-bit draw of the generator: one draw per
        element (torch.rand) cost more than the network's trunk. P(keep) is 1 - p rounded to a
        multiple of 2^-16 (exact for the paper's p = 0.5).
        """
        count = n * self.n_samples * width
        words = torch.randint(-2 ** 63, 2 ** 63 - 1, ((count + 3) // 4,), generator=generator, dtype=torch.int64)
        uniform = words.view(torch.int16)[:count].view(n, self.n_samples, width)  # uniform on [-2^15, 2^15)
        return uniform >= min(round(self.p * 65536) - 32768, 32767)

    @torch.no_grad()
    def predict_returns(self, snippets: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """snippets (S, L, D) -> (S, passes) summed rewards, one mask per state and pass."""
        s, length, d = snippets.shape
        return self.predict_rewards(snippets.reshape(s * length, d), generator).reshape(s, length, -1).sum(1)

    @torch.no_grad()
    def mean_reward(self, states: torch.Tensor) -> torch.Tensor:
        """(n,) the dropout network's expectation: no mask, as at test time."""
        return torch.cat([self.head(self._features(c)).squeeze(-1) for c in states.split(self.chunk_states)])
