"""Bootstrapping Error Accumulation Reduction (Kumar, Fu, Tucker & Levine 2019).

Support matching: the actor may put its mass anywhere the behaviour policy has support, as
measured by the MMD between its samples and a behaviour VAE's, held under ``mmd_threshold``
by a Lagrange multiplier. Per update, on (s, a, r, s', d), in the authors' order:

    VAE:     min  E[ ||a - D(s, z)||^2 ] + kl_weight KL(q(z|s, a) || N(0, I))
    critic:  min_Q sum_e E[ (Q_e(s, a) - y)^2 ],
             y = r + gamma (1 - d) max_j [ lambda min_e Q'_e(s', a_j)
                                           + (1 - lambda) max_e Q'_e(s', a_j) ]
             a_j ~ pi'(.|s'), j = 1..n_target_samples
    actor:   min_pi E[ -min_e Qbar_e(s) + std_weight std_e Qbar_e(s) + alpha MMD(s) ]
             Qbar_e(s) = mean over m samples a ~ pi(.|s) of Q_e(s, a); MMD between m pre-tanh
             samples of pi and m pre-tanh VAE decodes; before ``warmup_steps`` only alpha MMD
    alpha:   max_{log alpha} E[ alpha (MMD(s) - mmd_threshold) ],  log alpha clipped to [-5, 10]

then Polyak updates of the target critics and target actor. The actor is a tanh-Gaussian; the
critic ensemble is one ``QEnsemble``. ``act`` samples ``n_act_samples`` actions per state and
returns the one with the highest Q_1 (the BEAR code's select_action), from a generator
reseeded on every call so that it is a deterministic function of the observations.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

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
    Scalar,
    TanhGaussianActor,
    act_generator,
    critic_td_loss,
    frozen_copy,
    hidden_sizes_ok,
    observations_tensor,
    polyak,
    repeat_rows,
    soft_clipped_backup,
)
from opal_pipeline.store.keys import sub_seed

MMD_KERNELS = ("laplacian", "gaussian")
LOG_ALPHA_BOUNDS = (-5.0, 10.0)


@dataclass(frozen=True)
class BEARConfig:
    """Hyper-parameters of BEAR; defaults follow Kumar et al.'s code (MMD, 'auto' Lagrange)."""

    gamma: float = 0.99
    """Discount factor."""
    n_critics: int = 2
    """Size of the Q ensemble."""
    lmbda: float = 0.75
    """Weight of min over critics in the soft clipped double-Q target."""
    n_target_samples: int = 10
    """Target-actor samples per next state in the TD target."""
    n_mmd_samples: int = 5
    """Samples per state (from the actor and from the VAE) in the MMD estimate and Qbar."""
    n_act_samples: int = 10
    """Actor samples per state when acting (the highest-Q_1 one is returned)."""
    mmd_kernel: str = "laplacian"
    """'laplacian' exp(-|x - y|_1 / (2 sigma)) or 'gaussian' exp(-|x - y|^2 / (2 sigma))."""
    mmd_sigma: float = 20.0
    """Kernel width sigma of the MMD."""
    mmd_threshold: float = 0.05
    """MMD level epsilon the Lagrange multiplier enforces."""
    init_log_alpha: float = 0.0
    """Initial log of the Lagrange multiplier alpha."""
    std_weight: float = 0.0
    """Weight of the ensemble std of Qbar in the actor loss (lambda sqrt((1-delta)/delta))."""
    warmup_steps: int = 40_000
    """Updates during which the actor only matches support (its loss is alpha MMD)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    vae_lr: float = 3e-4
    """Adam learning rate of the VAE."""
    alpha_lr: float = 1e-3
    """Adam learning rate of log alpha."""
    kl_weight: float = 0.5
    """Weight of the KL term in the VAE loss."""
    latent_dim: int | None = None
    """VAE latent size; None = 2 * act_dim."""
    tau: float = 5e-3
    """Polyak rate of the target critics and target actor."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor MLP (ReLU)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic MLP (ReLU)."""
    vae_hidden: tuple[int, ...] = (750, 750)
    """Hidden layer widths of the VAE encoder and decoder."""
    normalize_observations: bool = True
    """Standardise observations with dataset mean/std, fitted at the first prepare()."""

    def __post_init__(self) -> None:
        check_unit_interval("BEARConfig", gamma=self.gamma, lmbda=self.lmbda, tau=self.tau)
        check_positive(
            "BEARConfig", n_critics=self.n_critics, n_target_samples=self.n_target_samples,
            n_mmd_samples=self.n_mmd_samples, n_act_samples=self.n_act_samples,
            mmd_sigma=self.mmd_sigma, mmd_threshold=self.mmd_threshold, actor_lr=self.actor_lr,
            critic_lr=self.critic_lr, vae_lr=self.vae_lr, alpha_lr=self.alpha_lr,
            kl_weight=self.kl_weight,
        )
        if self.mmd_kernel not in MMD_KERNELS:
            raise ValueError(
                f"BEARConfig: 'mmd_kernel' must be one of {MMD_KERNELS} (got {self.mmd_kernel!r})"
            )
        if self.std_weight < 0 or self.warmup_steps < 0:
            raise ValueError(
                f"BEARConfig: 'std_weight' and 'warmup_steps' must be >= 0 "
                f"(got {self.std_weight}, {self.warmup_steps})"
            )
        if self.latent_dim is not None and not self.latent_dim > 0:
            raise ValueError(
                f"BEARConfig: 'latent_dim' must be > 0 or null (got {self.latent_dim})"
            )
        hidden_sizes_ok("BEARConfig", actor_hidden=self.actor_hidden,
                        critic_hidden=self.critic_hidden, vae_hidden=self.vae_hidden)


def mmd(x: torch.Tensor, y: torch.Tensor, kernel: str, sigma: float) -> torch.Tensor:
    """(B,) MMD between sample sets x (B, n, A) and y (B, m, A), as in the BEAR code.

    sqrt(E k(x, x') + E k(y, y') - 2 E k(x, y) + 1e-6) with the V-statistic (all pairs, self
    pairs included) and k = exp(-d / (2 sigma)), d the L1 (laplacian) or squared L2 (gaussian)
    distance.
    """
    def mean_kernel(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        diff = a.unsqueeze(2) - b.unsqueeze(1)                                    # (B, n, m, A)
        dist = diff.abs().sum(-1) if kernel == "laplacian" else diff.square().sum(-1)
        return torch.exp(-dist / (2.0 * sigma)).mean(dim=(1, 2))

    return (mean_kernel(x, x) + mean_kernel(y, y) - 2.0 * mean_kernel(x, y) + 1e-6).sqrt()


class BEAR:
    """BEAR-MMD: behaviour VAE, tanh-Gaussian actor, Q ensemble, Lagrange-tuned MMD weight."""

    refresh_period = 0

    def __init__(self, obs_dim: int, act_dim: int, config: BEARConfig, seed: int) -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        gen = torch.Generator().manual_seed(seed)
        latent = config.latent_dim or 2 * act_dim
        self.obs_norm = ObsNormalizer(obs_dim)
        self.vae = VAE(obs_dim, act_dim, latent, config.vae_hidden, gen)
        self.actor = TanhGaussianActor(obs_dim, act_dim, config.actor_hidden, gen,
                                       log_std_bounds=(-5.0, 2.0))
        self.actor_target = frozen_copy(self.actor)
        self.critic = QEnsemble(config.n_critics, obs_dim, act_dim, config.critic_hidden, gen)
        self.critic_target = frozen_copy(self.critic)
        self.log_alpha = Scalar(config.init_log_alpha)
        self.vae_optimizer = torch.optim.Adam(self.vae.parameters(), lr=config.vae_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=config.critic_lr, fused=True)
        self.actor_optimizer = torch.optim.Adam(
            [
                {"params": list(self.actor.parameters()), "lr": config.actor_lr},
                {"params": list(self.log_alpha.parameters()), "lr": config.alpha_lr},
            ],
            fused=True,
        )
        self.generator = torch.Generator().manual_seed(sub_seed(seed, "rl/actions"))
        self.num_updates = 0
        self._state = AlgorithmState(
            "BEAR",
            {"obs_norm": self.obs_norm, "vae": self.vae, "actor": self.actor,
             "actor_target": self.actor_target, "critic": self.critic,
             "critic_target": self.critic_target, "log_alpha": self.log_alpha},
            {"vae_optimizer": self.vae_optimizer, "critic_optimizer": self.critic_optimizer,
             "actor_optimizer": self.actor_optimizer},
            self.generator,
        )

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """Fit the observation normaliser once; BEAR needs no per-transition fields."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        return {}

    # ------------------------------------------------------------ losses

    @torch.no_grad()
    def td_target(self, batch: Batch, next_n: torch.Tensor) -> torch.Tensor:
        """(B,) soft clipped double-Q target, maximised over n target-actor samples."""
        n, batch_size = self.config.n_target_samples, next_n.shape[0]
        mu, log_std = self.actor_target(next_n)
        actions, _, _ = TanhGaussianActor.sample_from(mu, log_std, self.generator, n)   # (B, n, A)
        q = self.critic_target(repeat_rows(next_n, n), actions.reshape(batch_size * n, -1))
        next_q = soft_clipped_backup(q, self.config.lmbda, n)
        return batch.rewards + self.config.gamma * (1.0 - batch.terminals) * next_q

    def critic_loss(self, obs_n: torch.Tensor, actions: torch.Tensor, target: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(sum over critics of E[(Q_e(s, a) - y)^2], Q(s, a) (E, B))."""
        q = self.critic(obs_n, actions)
        return critic_td_loss(q, target), q

    def actor_loss(self, obs_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(actor loss + log alpha's Lagrange loss, MMD (B,), min_e Qbar_e (B,))."""
        m, batch_size = self.config.n_mmd_samples, obs_n.shape[0]
        obs_rep = repeat_rows(obs_n, m)
        with torch.no_grad():
            behaviour_raw = self.vae.decode_raw(obs_rep, self.generator).view(batch_size, m, -1)
        mu, log_std = self.actor(obs_n)
        actions, _, raw = TanhGaussianActor.sample_from(mu, log_std, self.generator, m)
        divergence = mmd(raw, behaviour_raw, self.config.mmd_kernel, self.config.mmd_sigma)
        alpha = self.log_alpha().exp()
        loss = alpha.detach() * divergence
        q = self.critic(obs_rep, actions.reshape(batch_size * m, -1), detach_params=True)
        q_bar = q.view(q.shape[0], batch_size, m).mean(dim=2)                      # (E, B)
        q_min = q_bar.min(dim=0).values
        if self.num_updates >= self.config.warmup_steps:
            loss = loss - q_min
            if self.config.std_weight > 0:
                loss = loss + self.config.std_weight * q_bar.std(dim=0, correction=0)
        lagrange_loss = -(alpha * (divergence.detach() - self.config.mmd_threshold))
        return (loss + lagrange_loss).mean(), divergence, q_min

    # ------------------------------------------------------------ the step

    def update(self, batch: Batch) -> dict[str, float]:
        """One VAE, critic, and actor + multiplier step (in that order); then Polyak targets."""
        obs_n = self.obs_norm(batch.observations)
        next_n = self.obs_norm(batch.next_observations)

        vae_loss, recon_loss, kl = self.vae.loss(obs_n, batch.actions, self.config.kl_weight,
                                                 self.generator)
        optimizer_step(self.vae_optimizer, vae_loss)

        target = self.td_target(batch, next_n)
        critic_loss, q = self.critic_loss(obs_n, batch.actions, target)
        optimizer_step(self.critic_optimizer, critic_loss)

        actor_loss, divergence, q_min = self.actor_loss(obs_n)
        optimizer_step(self.actor_optimizer, actor_loss)
        with torch.no_grad():
            self.log_alpha.value.clamp_(*LOG_ALPHA_BOUNDS)

        polyak(self.critic_target, self.critic, self.config.tau)
        polyak(self.actor_target, self.actor, self.config.tau)
        self.num_updates += 1
        with torch.no_grad():
            loss = vae_loss + critic_loss + actor_loss
            stats = torch.stack([loss, vae_loss, recon_loss, kl, critic_loss, actor_loss,
                                 divergence.mean(), self.log_alpha().exp(), q.mean(),
                                 q_min.mean(), target.mean()]).tolist()
        keys = ("loss", "vae_loss", "recon_loss", "kl", "critic_loss", "actor_loss", "mmd",
                "alpha", "q_data", "q_policy", "td_target")
        return dict(zip(keys, stats))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """argmax_j Q_1(s, a_j), a_j ~ pi(.|s), j = 1..n_act_samples: (B, A) float32 in [-1, 1]."""
        obs = observations_tensor(observations, self.obs_dim, "BEAR")
        n = self.config.n_act_samples
        with torch.inference_mode():
            obs_n = self.obs_norm(obs)
            mu, log_std = self.actor(obs_n)
            candidates, _, _ = TanhGaussianActor.sample_from(mu, log_std, act_generator(), n)
            q1 = self.critic(repeat_rows(obs_n, n), candidates.reshape(-1, self.act_dim))[0]
            best = q1.view(-1, n).argmax(dim=1)
            chosen = candidates[torch.arange(best.shape[0]), best]
        return chosen.numpy().astype(np.float32, copy=False)

    # ------------------------------------------------------------ state

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, targets, multiplier, obs statistics, Adam states, sampler RNG, counter."""
        return self._state.save(self.num_updates)

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        self.num_updates = self._state.load(state)
