"""Batch-Constrained deep Q-learning, continuous version (Fujimoto, Meger & Precup 2019).

The policy only picks among actions the behaviour data makes likely: a conditional VAE
G(a|s) proposes actions, a perturbation actor xi(s, a) moves each by at most phi, and the
critic chooses. Per update, on (s, a, r, s', d), in the authors' order:

    VAE:     min  E[ ||a - D(s, z)||^2 ] + kl_weight KL(q(z|s, a) || N(0, I))
    critic:  min_Q sum_e E[ (Q_e(s, a) - y)^2 ],
             y = r + gamma (1 - d) max_j [ lambda min_e Q'_e(s', a_j)
                                           + (1 - lambda) max_e Q'_e(s', a_j) ]
             a_j = xi'(s', G(s')_j), j = 1..n   (soft clipped double Q over n proposals)
    actor:   max_xi E[ Q_1(s, xi(s, G(s))) ]

then Polyak updates of the target critics and target actor. ``act`` proposes
``n_act_samples`` perturbed actions per state and returns the one with the highest Q_1; it
draws its latents from a generator reseeded on every call, so it is a deterministic function
of the observations. The twin critics are one ``QEnsemble``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from opal_pipeline.rl.base import (
    AlgorithmState,
    Batch,
    DatasetTensors,
    check_positive,
    check_unit_interval,
    optimizer_step,
)
from opal_pipeline.rl.modules import (
    VAE,
    ObsNormalizer,
    QEnsemble,
    act_generator,
    critic_td_loss,
    frozen_copy,
    hidden_sizes_ok,
    in_chunks,
    mlp,
    observations_tensor,
    polyak,
    repeat_rows,
    soft_clipped_backup,
)
from opal_pipeline.store.keys import sub_seed


@dataclass(frozen=True)
class BCQConfig:
    """Hyper-parameters of continuous BCQ; defaults follow Fujimoto et al.'s code."""

    gamma: float = 0.99
    """Discount factor."""
    phi: float = 0.05
    """Largest perturbation xi may add to a VAE proposal, per action dimension."""
    lmbda: float = 0.75
    """Weight of min over critics in the soft clipped double-Q target (1 = clipped double Q)."""
    n_target_samples: int = 10
    """VAE proposals per next state in the TD target."""
    n_act_samples: int = 10
    """VAE proposals per state when acting."""
    actor_lr: float = 1e-3
    """Adam learning rate of the perturbation actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the twin critics."""
    vae_lr: float = 1e-3
    """Adam learning rate of the VAE."""
    kl_weight: float = 0.5
    """Weight of the KL term in the VAE loss."""
    latent_dim: int | None = None
    """VAE latent size; None = 2 * act_dim."""
    tau: float = 5e-3
    """Polyak rate of the target critics and target actor."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the perturbation actor (the BCQ code uses (400, 300))."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic (the BCQ code uses (400, 300))."""
    vae_hidden: tuple[int, ...] = (750, 750)
    """Hidden layer widths of the VAE encoder and decoder."""
    normalize_observations: bool = True
    """Standardise observations with dataset mean/std, fitted at the first prepare()."""

    def __post_init__(self) -> None:
        check_unit_interval("BCQConfig", gamma=self.gamma, lmbda=self.lmbda, tau=self.tau)
        check_positive(
            "BCQConfig", phi=self.phi, n_target_samples=self.n_target_samples,
            n_act_samples=self.n_act_samples, actor_lr=self.actor_lr, critic_lr=self.critic_lr,
            vae_lr=self.vae_lr, kl_weight=self.kl_weight,
        )
        if self.latent_dim is not None and not self.latent_dim > 0:
            raise ValueError(f"BCQConfig: 'latent_dim' must be > 0 or null (got {self.latent_dim})")
        hidden_sizes_ok("BCQConfig", actor_hidden=self.actor_hidden,
                        critic_hidden=self.critic_hidden, vae_hidden=self.vae_hidden)


class Perturbation(nn.Module):
    """xi(s, a) = clip(a + phi * tanh(MLP(s, a)), -1, 1): (B, D), (B, A) -> (B, A)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], phi: float,
                 generator: torch.Generator) -> None:
        super().__init__()
        self.phi = phi
        self.net = mlp(obs_dim + act_dim, hidden_sizes, act_dim, generator)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        shift = self.phi * torch.tanh(self.net(torch.cat([obs, actions], dim=-1)))
        return (actions + shift).clamp(-1.0, 1.0)


class BCQ:
    """Continuous BCQ: VAE proposals, perturbation actor, twin critics, Polyak targets."""

    refresh_period = 0

    def __init__(self, obs_dim: int, act_dim: int, config: BCQConfig, seed: int) -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        gen = torch.Generator().manual_seed(seed)
        latent = config.latent_dim or 2 * act_dim
        self.obs_norm = ObsNormalizer(obs_dim)
        self.vae = VAE(obs_dim, act_dim, latent, config.vae_hidden, gen)
        self.actor = Perturbation(obs_dim, act_dim, config.actor_hidden, config.phi, gen)
        self.actor_target = frozen_copy(self.actor)
        self.critic = QEnsemble(2, obs_dim, act_dim, config.critic_hidden, gen)
        self.critic_target = frozen_copy(self.critic)
        self.vae_optimizer = torch.optim.Adam(self.vae.parameters(), lr=config.vae_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=config.critic_lr, fused=True)
        self.actor_optimizer = torch.optim.Adam(
            self.actor.parameters(), lr=config.actor_lr, fused=True)
        self.generator = torch.Generator().manual_seed(sub_seed(seed, "rl/actions"))
        self.num_updates = 0
        self._state = AlgorithmState(
            "BCQ",
            {"obs_norm": self.obs_norm, "vae": self.vae, "actor": self.actor,
             "actor_target": self.actor_target, "critic": self.critic,
             "critic_target": self.critic_target},
            {"vae_optimizer": self.vae_optimizer, "critic_optimizer": self.critic_optimizer,
             "actor_optimizer": self.actor_optimizer},
            self.generator,
        )

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """Fit the observation normaliser once; BCQ needs no per-transition fields."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        return {}

    # ------------------------------------------------------------ losses

    @torch.no_grad()
    def td_target(self, batch: Batch, next_n: torch.Tensor) -> torch.Tensor:
        """(B,) soft clipped double-Q target, maximised over n perturbed VAE proposals."""
        n = self.config.n_target_samples
        next_rep = repeat_rows(next_n, n)
        proposals = in_chunks(
            lambda obs: self.actor_target(obs, self.vae.decode(obs, self.generator)), next_rep)
        q = self.critic_target(next_rep, proposals)                               # (2, B n)
        next_q = soft_clipped_backup(q, self.config.lmbda, n)
        return batch.rewards + self.config.gamma * (1.0 - batch.terminals) * next_q

    def critic_loss(self, obs_n: torch.Tensor, actions: torch.Tensor, target: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(sum over critics of E[(Q_e(s, a) - y)^2], Q(s, a) (2, B))."""
        q = self.critic(obs_n, actions)
        return critic_td_loss(q, target), q

    def actor_loss(self, obs_n: torch.Tensor) -> torch.Tensor:
        """-E[Q_1(s, xi(s, G(s)))], critic weights detached."""
        with torch.no_grad():
            proposals = self.vae.decode(obs_n, self.generator)
        perturbed = self.actor(obs_n, proposals)
        return -self.critic(obs_n, perturbed, detach_params=True)[0].mean()

    # ------------------------------------------------------------ the step

    def update(self, batch: Batch) -> dict[str, float]:
        """One VAE step, one critic step, one actor step (in that order); then Polyak targets."""
        obs_n = self.obs_norm(batch.observations)
        next_n = self.obs_norm(batch.next_observations)

        vae_loss, recon_loss, kl = self.vae.loss(obs_n, batch.actions, self.config.kl_weight,
                                                 self.generator)
        optimizer_step(self.vae_optimizer, vae_loss)

        target = self.td_target(batch, next_n)
        critic_loss, q = self.critic_loss(obs_n, batch.actions, target)
        optimizer_step(self.critic_optimizer, critic_loss)

        actor_loss = self.actor_loss(obs_n)
        optimizer_step(self.actor_optimizer, actor_loss)

        polyak(self.critic_target, self.critic, self.config.tau)
        polyak(self.actor_target, self.actor, self.config.tau)
        self.num_updates += 1
        with torch.no_grad():
            loss = vae_loss + critic_loss + actor_loss
            stats = torch.stack([loss, vae_loss, recon_loss, kl, critic_loss, actor_loss,
                                 q.mean(), target.mean()]).tolist()
        keys = ("loss", "vae_loss", "recon_loss", "kl", "critic_loss", "actor_loss", "q_data",
                "td_target")
        return dict(zip(keys, stats))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """argmax_j Q_1(s, xi(s, G(s)_j)) over n_act_samples proposals; (B, A) float32."""
        obs = observations_tensor(observations, self.obs_dim, "BCQ")
        n = self.config.n_act_samples
        with torch.inference_mode():
            obs_rep = repeat_rows(self.obs_norm(obs), n)
            candidates = self.actor(obs_rep, self.vae.decode(obs_rep, act_generator()))
            q1 = self.critic(obs_rep, candidates)[0].view(-1, n)
            best = q1.argmax(dim=1)
            chosen = candidates.view(-1, n, self.act_dim)[torch.arange(best.shape[0]), best]
        return chosen.numpy().astype(np.float32, copy=False)

    # ------------------------------------------------------------ state

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, targets, obs statistics, Adam states, sampler RNG and the update counter."""
        return self._state.save(self.num_updates)

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        self.num_updates = self._state.load(state)
