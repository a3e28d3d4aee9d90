"""MC-dropout reward network: one MLP, dropout on its last hidden layer (Gal & Ghahramani).

At query time the network up to the dropout layer is computed once per state, and only
the masked last layer is repeated for each of the `passes` stochastic samples.

Two mask layouts (`mask_mode`):
- ``per_state``: a fresh mask for every state (and pass), in training and at query time;
- ``per_pair`` (the authors' ``DropoutNet.cum_return``): one mask per pass, shared by every
  state of both snippets of a pair; training draws one mask per labelled pair. With a
  linear head a snippet's return under mask m is ``(sum_t h_t) . (w * m) / (1 - p) + L b``,
  so fresh per-pair masks cost one (P, passes, H) mask tensor, not a forward pass per pair;
  with a ReLU head each state's masked reward is ``relu(h_t . (w * m) / (1 - p) + b)``, one
  (L, H) x (H, passes) product per snippet, still no second pass through the trunk.

Two heads (`output`):
- ``linear``: r(s) = w . h(s) + b, any sign;
- ``relu`` (the authors' ``DropoutNet``, ``utils.py:477``): r(s) = relu(w . h(s) + b) >= 0.
  On data whose episodes end at a fall a non-negative reward is a premium on staying alive,
  which Bradley-Terry's free offset otherwise leaves to chance
  (docs/results/analysis/hopper-medium-reward-offset.md).
"""

from __future__ import annotations

import torch
from torch import nn

from opal_pipeline.preference.layers import linear_init
from opal_pipeline.store.keys import derive_seed

MASK_MODES = ("per_state", "per_pair")
OUTPUTS = ("linear", "relu")


def _seeded_linear(fan_in: int, fan_out: int, generator: torch.Generator) -> nn.Linear:
    """nn.Linear(fan_in, fan_out) initialised as nn.Linear does, from `generator` (the global
    generator is not drawn from: the layer is made uninitialised)."""
    layer = torch.nn.utils.skip_init(nn.Linear, fan_in, fan_out)
    weight, bias = linear_init(fan_in, fan_out, 1, generator)
    with torch.no_grad():
        layer.weight.copy_(weight[0].T)
        layer.bias.copy_(bias[0, 0])
    return layer


class DropoutRewardNet(nn.Module):
    """r(s) with dropout p on the last hidden layer; `n_samples` = MC passes at query time.

    Initial weights and training masks come from generators seeded by
    ``derive_seed(seed, purpose)``; the global torch generator is never touched. `init_draw`
    k > 0 draws the initial weights from another generator (a re-drawn dead head,
    preference/dead_head.py); the training masks stay those of `seed`.
    """

    train_members = 1

    def __init__(self, obs_dim: int, hidden_sizes: tuple[int, ...], dropout: float, passes: int, seed: int,
                 obs_mean: torch.Tensor | None = None, obs_std: torch.Tensor | None = None,
                 chunk_states: int = 4096, mask_mode: str = "per_state", output: str = "linear",
                 init_draw: int = 0):
        super().__init__()
        if mask_mode not in MASK_MODES:
            raise ValueError(f"unknown dropout mask mode {mask_mode!r}; expected one of {MASK_MODES}")
        if output not in OUTPUTS:
            raise ValueError(f"unknown dropout output {output!r}; expected one of {OUTPUTS}")
        self.output = output
        self.n_samples = passes
        self.p = dropout
        self.mask_mode = mask_mode
        self.chunk_states = chunk_states
        init_purpose = "reward/dropout/init" if init_draw == 0 else f"reward/dropout/init/redraw{init_draw}"
        init = torch.Generator().manual_seed(derive_seed(seed, init_purpose))
        sizes = (obs_dim, *hidden_sizes)
        self.trunk = nn.Sequential(*[m for a, b in zip(sizes[:-1], sizes[1:])
                                     for m in (_seeded_linear(a, b, init), nn.ReLU())])
        self.head = _seeded_linear(sizes[-1], 1, init)
        self.train_generator = torch.Generator().manual_seed(derive_seed(seed, "reward/dropout/train"))
        self.register_buffer("obs_mean", torch.zeros(obs_dim) if obs_mean is None else obs_mean.float())
        self.register_buffer("obs_std", torch.ones(obs_dim) if obs_std is None else obs_std.float().clamp_min(1e-6))

    def _features(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk((x - self.obs_mean) / self.obs_std)

    def _activate(self, head_out: torch.Tensor) -> torch.Tensor:
        """The head's output activation, elementwise: identity (linear) or relu."""
        return torch.relu(head_out) if self.output == "relu" else head_out

    def member_rewards(self, states: torch.Tensor) -> torch.Tensor:
        """states (1, B, L, D) -> (1, B, L), with gradient. per_state: a fresh dropout mask per
        state; per_pair: rows (2i, 2i+1) are the two snippets of pair i and share one mask."""
        h = self._features(states)
        if self.mask_mode == "per_pair":
            m, b, _, width = h.shape
            keep = torch.rand((m, b // 2, 1, width), generator=self.train_generator) >= self.p
            keep = keep.repeat_interleave(2, dim=1)
        else:
            keep = torch.rand(h.shape, generator=self.train_generator) >= self.p
        h = h * keep / (1.0 - self.p)
        return self._activate(self.head(h).squeeze(-1))

    @torch.no_grad()
    def predict_rewards(self, states: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """states (n, D) -> (n, passes): the trunk once, the masked head `passes` times."""
        generator = generator or torch.Generator().manual_seed(0)
        w = self.head.weight.reshape(-1)  # (H,)
        out = []
        for chunk in states.split(self.chunk_states):
            hw = self._features(chunk) * w / (1.0 - self.p)  # (n, H)
            keep = self._keep_masks(chunk.shape[0], hw.shape[1], generator)
            out.append(self._activate(torch.bmm(keep.to(hw.dtype), hw.unsqueeze(-1)).squeeze(-1) + self.head.bias))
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
        """(n,) the mask-free network, as at test time: the dropout posterior's mean under
        inverted scaling for a linear head; for a ReLU head, relu of that mean."""
        return torch.cat([self._activate(self.head(self._features(c)).squeeze(-1))
                          for c in states.split(self.chunk_states)])

    @torch.no_grad()
    def predict_pair_returns(self, snippets: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(P, passes) returns of the left and right snippets of pairs (left, right: (P,) rows
        of snippets (S, L, D)). per_pair: pass k of pair i uses one mask for all 2L states;
        per_state: `predict_returns` indexed (a fresh mask per state)."""
        generator = generator or torch.Generator().manual_seed(0)
        if self.mask_mode == "per_state":
            returns = self.predict_returns(snippets, generator)
            return returns[left], returns[right]
        s, length, d = snippets.shape
        features = torch.cat([self._features(c) for c in snippets.reshape(s * length, d).split(self.chunk_states)])
        keep = self._keep_masks(len(left), features.shape[1], generator).to(features.dtype)  # (P, passes, H)
        if self.output == "relu":
            return self._relu_pair_returns(features.reshape(s, length, -1), left, right, keep)
        summed = features.reshape(s, length, -1).sum(1) * self.head.weight.reshape(-1) / (1.0 - self.p)  # (S, H)
        bias = length * self.head.bias
        return (torch.bmm(keep, summed[left].unsqueeze(-1)).squeeze(-1) + bias,
                torch.bmm(keep, summed[right].unsqueeze(-1)).squeeze(-1) + bias)

    def _relu_pair_returns(self, features: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                           keep: torch.Tensor, pairs_per_chunk: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
        """(P, passes) returns of both snippets when the head is a ReLU: features (S, L, H),
        keep (P, passes, H); pass k of pair i weights every state of both snippets by
        keep[i, k] * w / (1 - p), then relu per state, then the sum over the snippet."""
        masked_w = keep * self.head.weight.reshape(1, 1, -1) / (1.0 - self.p)  # (P, passes, H)
        out_left, out_right = [], []
        for start in range(0, len(left), pairs_per_chunk):
            w = masked_w[start:start + pairs_per_chunk].transpose(1, 2)  # (c, H, passes)
            for rows, out in ((left, out_left), (right, out_right)):
                per_state = torch.bmm(features[rows[start:start + pairs_per_chunk]], w) + self.head.bias
                out.append(torch.relu(per_state).sum(1))  # (c, L, passes) -> (c, passes)
        return torch.cat(out_left), torch.cat(out_right)
