"""Conservative Q-Learning (Kumar et al. 2020), SAC-based, as in the authors' rlkit code.

OPAL's second offline RL algorithm (paper appendix B: policy lr 1e-4, critic lr 3e-4, min-Q
weight 5.0, Lagrange threshold -1.0, i.e. no Lagrange, min-Q version 3, 10 sampled actions,
policy evaluation start 0). Per update, on a minibatch (s, a, r, s', d):

    actor:   min_pi  E[ alpha log pi(a~|s) - min_e Q_e(s, a~) ],  a~ ~ pi(.|s)  (reparameterised)
    alpha:   min     E[ -log alpha (log pi(a~|s) + target_entropy) ]
    critic:  min_Q   sum_e E[ (Q_e(s, a) - y)^2 ]
                     + w ( temp E[ logsumexp_j (Q_e(s, a_j) - log rho_j) / temp ] - E[Q_e(s, a)] )
             y = r + gamma (1 - d) min_e Q'_e(s', a'),  a' ~ pi(.|s')   (no entropy in y by default)

The a_j of min-Q version 3 are n uniform actions (density 0.5^A), n policy actions drawn at s
and n drawn at s' (all evaluated at s, as in the CQL code), each importance-corrected by its
(detached) log-density; version 2 uses the plain logsumexp over those plus the data action.
With ``with_lagrange`` the weight w is multiplied by alpha' >= 0, tuned so that the gap stays
at ``lagrange_threshold``.

All four losses read the networks as they were before the step (as rlkit computes them), so
they are summed and minimised with one backward pass and one fused Adam step whose parameter
groups carry the separate learning rates; the actor's Q term uses detached critic weights.
The twin critics are one ``QEnsemble`` and every Q evaluation of the step (data action plus
3n sampled actions per state) is a single batched forward pass.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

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
    Scalar,
    TanhGaussianActor,
    critic_td_loss,
    hidden_sizes_ok,
    observations_tensor,
    polyak,
)
from opal_pipeline.rl.sac import build_backbone
from opal_pipeline.store.keys import sub_seed


@dataclass(frozen=True)
class CQLConfig:
    """Hyper-parameters of CQL(H); defaults follow the OPAL paper / the CQL authors' code."""

    gamma: float = 0.99
    """Discount factor."""
    RENAMED: ClassVar[dict[str, str]] = {"policy_lr": "actor_lr"}
    """Old config names -> new ones (refused with a pointer to the new)."""

    actor_lr: float = 1e-4
    """Adam learning rate of the actor (and of the entropy temperature alpha)."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics (and of the Lagrange multiplier alpha')."""
    tau: float = 5e-3
    """Polyak rate of the target critics, updated every step."""
    min_q_weight: float = 5.0
    """Weight w of the conservative (min-Q) term."""
    min_q_version: int = 3
    """3: importance-sampled logsumexp over random and policy actions; 2: plain logsumexp."""
    n_sampled_actions: int = 10
    """Actions per state of each kind (uniform, pi(.|s), pi(.|s')) in the logsumexp."""
    cql_temperature: float = 1.0
    """Temperature of the logsumexp in the conservative term."""
    with_lagrange: bool = False
    """Tune w automatically with a Lagrange multiplier alpha' (needs lagrange_threshold >= 0)."""
    lagrange_threshold: float = -1.0
    """Target gap for alpha'; the paper's -1.0 means 'off' in the CQL scripts (they use 5 or 10)."""
    auto_entropy: bool = True
    """Tune the entropy temperature alpha towards target_entropy; False keeps alpha = init_alpha."""
    target_entropy: float | None = None
    """Entropy target of the automatic tuning; None = -act_dim."""
    init_alpha: float = 1.0
    """Initial entropy temperature."""
    backup_entropy: bool = False
    """Subtract alpha log pi(a'|s') in y (False: the CQL code's deterministic backup)."""
    policy_eval_start: int = 0
    """Updates during which the actor does behaviour cloning (alpha log pi - log pi(a_data|s))."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor MLP (ReLU)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic MLP (ReLU)."""
    normalize_observations: bool = True
    """Standardise observations with dataset mean/std, fitted at the first prepare()."""

    def __post_init__(self) -> None:
        check_unit_interval("CQLConfig", gamma=self.gamma, tau=self.tau)
        check_positive(
            "CQLConfig", actor_lr=self.actor_lr, critic_lr=self.critic_lr,
            cql_temperature=self.cql_temperature, init_alpha=self.init_alpha,
            n_sampled_actions=self.n_sampled_actions,
        )
        if self.min_q_weight < 0:
            raise ValueError(f"CQLConfig: 'min_q_weight' must be >= 0 (got {self.min_q_weight})")
        if self.min_q_version not in (2, 3):
            raise ValueError(
                f"CQLConfig: 'min_q_version' must be 2 or 3 (got {self.min_q_version})"
            )
        if self.with_lagrange and self.lagrange_threshold < 0:
            raise ValueError(
                "CQLConfig: 'with_lagrange' needs 'lagrange_threshold' >= 0 "
                f"(got {self.lagrange_threshold}; the CQL paper uses 5.0 or 10.0)"
            )
        if self.policy_eval_start < 0:
            raise ValueError(
                f"CQLConfig: 'policy_eval_start' must be >= 0 (got {self.policy_eval_start})"
            )
        hidden_sizes_ok("CQLConfig", actor_hidden=self.actor_hidden,
                        critic_hidden=self.critic_hidden)


class CQL:
    """CQL on a SAC backbone: tanh-Gaussian actor, twin critics with Polyak targets."""

    refresh_period = 0

    def __init__(self, obs_dim: int, act_dim: int, config: CQLConfig, seed: int) -> None:
        build_backbone(self, obs_dim, act_dim, config, seed)
        self.log_alpha_prime = Scalar(0.0)
        groups = [
            {"params": list(self.critic.parameters()), "lr": config.critic_lr},
            {"params": list(self.actor.parameters()), "lr": config.actor_lr},
        ]
        if config.auto_entropy:
            groups.append({"params": list(self.log_alpha.parameters()), "lr": config.actor_lr})
        if config.with_lagrange:
            groups.append(
                {"params": list(self.log_alpha_prime.parameters()), "lr": config.critic_lr})
        self.optimizer = torch.optim.Adam(groups, fused=True)
        # Sampling noise of the updates; seeded apart from the initialisation stream.
        self.generator = torch.Generator().manual_seed(sub_seed(seed, "rl/actions"))
        self.num_updates = 0
        self._log_uniform_density = act_dim * math.log(0.5)
        self._state = AlgorithmState(
            "CQL",
            {"obs_norm": self.obs_norm, "actor": self.actor, "critic": self.critic,
             "critic_target": self.critic_target, "log_alpha": self.log_alpha,
             "log_alpha_prime": self.log_alpha_prime},
            {"optimizer": self.optimizer},
            self.generator,
        )

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """Fit the observation normaliser once; CQL needs no per-transition fields."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        return {}

    # ------------------------------------------------------------ losses

    def actor_loss(
        self, obs_n: torch.Tensor, actions: torch.Tensor, alpha: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(actor loss, log pi(a~|s) (B,), mu (B, A), log sigma (B, A)) at (B, D) obs."""
        mu, log_std = self.actor(obs_n)
        new_actions, logp, _ = TanhGaussianActor.sample_from(mu, log_std, self.generator)
        if self.num_updates < self.config.policy_eval_start:
            target = self.actor.log_prob(obs_n, actions)
        else:
            target = self.critic(obs_n, new_actions, detach_params=True).min(dim=0).values
        return (alpha * logp - target).mean(), logp, mu, log_std

    def alpha_loss(self, logp: torch.Tensor) -> torch.Tensor:
        """Temperature loss -log alpha * (log pi + target entropy), log pi detached."""
        return -(self.log_alpha() * (logp.detach() + self.target_entropy)).mean()

    @torch.no_grad()
    def td_target(self, batch: Batch, next_n: torch.Tensor, next_mu: torch.Tensor,
                  next_log_std: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """(B,) y = r + gamma (1 - d) min_e Q'_e(s', a'), a' ~ pi(.|s')."""
        next_actions, next_logp, _ = TanhGaussianActor.sample_from(
            next_mu, next_log_std, self.generator)
        next_q = self.critic_target(next_n, next_actions).min(dim=0).values
        if self.config.backup_entropy:
            next_q = next_q - alpha * next_logp
        return batch.rewards + self.config.gamma * (1.0 - batch.terminals) * next_q

    @torch.no_grad()
    def sampled_actions(self, mu: torch.Tensor, log_std: torch.Tensor, next_mu: torch.Tensor,
                        next_log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The 3n actions per state of the conservative term and their log-densities.

        Returns actions (B, 3n, A) = [uniform | pi(.|s) | pi(.|s')] and log rho (B, 3n).
        """
        n = self.config.n_sampled_actions
        batch_size = mu.shape[0]
        uniform = torch.rand((batch_size, n, self.act_dim), generator=self.generator) * 2.0 - 1.0
        current, current_logp, _ = TanhGaussianActor.sample_from(mu, log_std, self.generator, n)
        following, following_logp, _ = TanhGaussianActor.sample_from(
            next_mu, next_log_std, self.generator, n)
        log_rho = torch.cat([
            torch.full((batch_size, n), self._log_uniform_density), current_logp, following_logp,
        ], dim=1)
        return torch.cat([uniform, current, following], dim=1), log_rho

    def critic_loss(
        self, obs_n: torch.Tensor, actions: torch.Tensor, target: torch.Tensor,
        sampled: torch.Tensor, log_rho: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(TD loss, conservative gap per critic (2,), Q(s, a) (2, B), logsumexp (2, B)).

        One forward pass evaluates each critic on the data action and the 3n sampled actions.
        """
        batch_size, k = sampled.shape[:2]
        all_actions = torch.cat([actions.unsqueeze(1), sampled], dim=1)       # (B, 1 + 3n, A)
        all_obs = obs_n.unsqueeze(1).expand(batch_size, k + 1, obs_n.shape[1])
        q_all = self.critic(all_obs.reshape(batch_size * (k + 1), -1),
                            all_actions.reshape(batch_size * (k + 1), -1))
        q_all = q_all.view(q_all.shape[0], batch_size, k + 1)                 # (2, B, 1 + 3n)
        q_data = q_all[:, :, 0]
        td_loss = critic_td_loss(q_data, target)
        temp = self.config.cql_temperature
        if self.config.min_q_version == 3:
            logits = q_all[:, :, 1:] - log_rho
        else:
            logits = q_all
        logsumexp = temp * torch.logsumexp(logits / temp, dim=2)
        gap = logsumexp.mean(dim=1) - q_data.mean(dim=1)                      # (2,)
        return td_loss, gap, q_data, logsumexp

    def conservative_loss(self, gap: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(conservative penalty summed over critics, Lagrange loss of alpha' (0 if off))."""
        weighted = self.config.min_q_weight * gap
        if not self.config.with_lagrange:
            return weighted.sum(), torch.zeros(())
        alpha_prime = self.log_alpha_prime().exp().clamp(0.0, 1e6)
        excess = weighted - self.config.lagrange_threshold
        return (alpha_prime.detach() * excess).sum(), -(alpha_prime * excess.detach()).mean()

    # ------------------------------------------------------------ the step

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of actor, temperature, twin critics (and alpha'); then Polyak targets."""
        obs_n = self.obs_norm(batch.observations)
        next_n = self.obs_norm(batch.next_observations)
        alpha = self.log_alpha().detach().exp()

        actor_loss, logp, mu, log_std = self.actor_loss(obs_n, batch.actions, alpha)
        alpha_loss = self.alpha_loss(logp) if self.config.auto_entropy else torch.zeros(())
        with torch.no_grad():
            next_mu, next_log_std = self.actor(next_n)
            mu, log_std = mu.detach(), log_std.detach()
        target = self.td_target(batch, next_n, next_mu, next_log_std, alpha)
        sampled, log_rho = self.sampled_actions(mu, log_std, next_mu, next_log_std)
        td_loss, gap, q_data, _ = self.critic_loss(obs_n, batch.actions, target, sampled, log_rho)
        cql_loss, alpha_prime_loss = self.conservative_loss(gap)
        critic_loss = td_loss + cql_loss
        loss = critic_loss + actor_loss + alpha_loss + alpha_prime_loss

        optimizer_step(self.optimizer, loss)
        polyak(self.critic_target, self.critic, self.config.tau)
        self.num_updates += 1
        with torch.no_grad():
            stats = torch.stack([
                loss, critic_loss, td_loss, cql_loss, gap.mean(), actor_loss, alpha,
                self.log_alpha_prime().exp(), -logp.mean(), q_data.mean(), target.mean(),
            ]).tolist()
        keys = ("loss", "critic_loss", "td_loss", "cql_loss", "cql_gap", "actor_loss", "alpha",
                "alpha_prime", "entropy", "q_data", "td_target")
        return dict(zip(keys, stats))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions tanh(mu(s)), (B, A) float32 in [-1, 1], for (B, D) observations."""
        obs = observations_tensor(observations, self.obs_dim, "CQL")
        with torch.inference_mode():
            actions = self.actor.deterministic(self.obs_norm(obs))
        return actions.numpy().astype(np.float32, copy=False)

    # ------------------------------------------------------------ state

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, targets, temperatures, obs statistics, Adam state, sampler RNG, counter."""
        return self._state.save(self.num_updates)

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        self.num_updates = self._state.load(state)
