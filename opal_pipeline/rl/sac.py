"""Soft Actor-Critic (Haarnoja et al. 2018, "SAC: Algorithms and Applications"), the online
learner whose checkpoints and replay buffer become the D4RL-style behaviour datasets.

Per update, on a minibatch (s, a, r, s', d) drawn from the replay buffer:

    critic:  min_Q   sum_e E[ (Q_e(s, a) - y)^2 ],
             y = r + gamma (1 - d) ( min_e Q'_e(s', a') - alpha log pi(a'|s') ),  a' ~ pi(.|s')
    actor:   min_pi  E[ alpha log pi(a~|s) - min_e Q_e(s, a~) ],  a~ ~ pi(.|s)  (reparameterised)
    alpha:   min     E[ -log alpha (log pi(a~|s) + target_entropy) ],  target_entropy = -A
    targets: Q' <- (1 - tau) Q' + tau Q

As in rlkit's ``SACTrainer`` (the code D4RL's behaviour policies were trained with), all three
losses read the networks as they were before the step, so they are summed and minimised with
one backward pass and one Adam step whose parameter groups carry the learning rates; the
actor's Q term uses detached critic weights and the temperature loss a detached log pi, so
each loss moves only its own parameters. The twin critics are one ``QEnsemble``.

The class follows ``rl/base.OfflineAlgorithm`` (``update(batch)``, ``act``, flat
``state_dict``), so the shared offline tester applies to it unchanged; ``explore`` adds the
stochastic action the online loop (``rl/online.py``) needs. Observations are not normalised
by default (online data has no fixed statistics; published SAC does not normalise).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from opal_pipeline.rl.base import AlgorithmState, Batch, DatasetTensors, check_positive, check_unit_interval
from opal_pipeline.rl.modules import (
    QEnsemble,
    Scalar,
    TanhGaussianActor,
    critic_td_loss,
    frozen_copy,
    hidden_sizes_ok,
    observations_tensor,
    polyak,
)
from opal_pipeline.rl.modules import ObsNormalizer
from opal_pipeline.store.keys import sub_seed


@dataclass(frozen=True)
class SACConfig:
    """Hyper-parameters of SAC; defaults follow the SAC paper's table 1 (v2, auto temperature)."""

    gamma: float = 0.99
    """Discount factor."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of the log temperature."""
    tau: float = 5e-3
    """Polyak rate of the target critics, updated every step."""
    auto_entropy: bool = True
    """Tune the temperature alpha towards target_entropy; False keeps alpha = init_alpha."""
    target_entropy: float | None = None
    """Entropy target of the automatic tuning; None = -act_dim."""
    init_alpha: float = 1.0
    """Initial temperature."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor MLP (ReLU)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each critic MLP (ReLU)."""
    normalize_observations: bool = False
    """Standardise observations with dataset mean/std at the first prepare() (offline use only)."""

    def __post_init__(self) -> None:
        check_unit_interval("SACConfig", gamma=self.gamma, tau=self.tau)
        check_positive("SACConfig", actor_lr=self.actor_lr, critic_lr=self.critic_lr,
                       alpha_lr=self.alpha_lr, init_alpha=self.init_alpha)
        hidden_sizes_ok("SACConfig", actor_hidden=self.actor_hidden,
                        critic_hidden=self.critic_hidden)


def build_backbone(algo: Any, obs_dim: int, act_dim: int, config: Any, seed: int) -> None:
    """Give `algo` the SAC backbone (SAC's and CQL's): obs_norm, a tanh-Gaussian actor, twin
    critics and their frozen target, log_alpha and the target entropy. `config` has
    actor_hidden, critic_hidden, init_alpha and target_entropy; the initial weights come from
    one generator seeded `seed`, drawn actor first, then critics."""
    algo.obs_dim, algo.act_dim, algo.config = obs_dim, act_dim, config
    init_gen = torch.Generator().manual_seed(seed)
    algo.obs_norm = ObsNormalizer(obs_dim)
    algo.actor = TanhGaussianActor(obs_dim, act_dim, config.actor_hidden, init_gen)
    algo.critic = QEnsemble(2, obs_dim, act_dim, config.critic_hidden, init_gen)
    algo.critic_target = frozen_copy(algo.critic)
    algo.log_alpha = Scalar(math.log(config.init_alpha))
    algo.target_entropy = -float(act_dim) if config.target_entropy is None else float(config.target_entropy)


class SAC:
    """SAC: tanh-Gaussian actor, twin critics with Polyak targets, automatic temperature."""

    refresh_period = 0

    def __init__(self, obs_dim: int, act_dim: int, config: SACConfig, seed: int) -> None:
        build_backbone(self, obs_dim, act_dim, config, seed)
        groups = [
            {"params": list(self.critic.parameters()), "lr": config.critic_lr},
            {"params": list(self.actor.parameters()), "lr": config.actor_lr},
        ]
        if config.auto_entropy:
            groups.append({"params": list(self.log_alpha.parameters()), "lr": config.alpha_lr})
        self.optimizer = torch.optim.Adam(groups, fused=True)
        # Reparameterisation noise of the updates; seeded apart from the initialisation stream.
        self.generator = torch.Generator().manual_seed(sub_seed(seed, "rl/actions"))
        self.num_updates = 0
        self._state = AlgorithmState(
            "SAC",
            {"obs_norm": self.obs_norm, "actor": self.actor, "critic": self.critic,
             "critic_target": self.critic_target, "log_alpha": self.log_alpha},
            {"optimizer": self.optimizer},
            self.generator,
        )

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """Fit the observation normaliser once if configured; SAC needs no per-transition fields."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        return {}

    # ------------------------------------------------------------ losses

    def actor_loss(self, obs_n: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(actor loss, log pi(a~|s) (B,)) at (B, D) normalised observations."""
        mu, log_std = self.actor(obs_n)
        new_actions, logp, _ = TanhGaussianActor.sample_from(mu, log_std, self.generator)
        q_new = self.critic(obs_n, new_actions, detach_params=True).min(dim=0).values
        return (alpha * logp - q_new).mean(), logp

    def alpha_loss(self, logp: torch.Tensor) -> torch.Tensor:
        """Temperature loss -log alpha * (log pi + target entropy), log pi detached."""
        return -(self.log_alpha() * (logp.detach() + self.target_entropy)).mean()

    @torch.no_grad()
    def td_target(self, batch: Batch, next_n: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """(B,) y = r + gamma (1 - d) (min_e Q'_e(s', a') - alpha log pi(a'|s')), a' ~ pi(.|s')."""
        next_mu, next_log_std = self.actor(next_n)
        next_actions, next_logp, _ = TanhGaussianActor.sample_from(
            next_mu, next_log_std, self.generator)
        next_q = self.critic_target(next_n, next_actions).min(dim=0).values - alpha * next_logp
        return batch.rewards + self.config.gamma * (1.0 - batch.terminals) * next_q

    # ------------------------------------------------------------ the step

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of actor, temperature and twin critics; then Polyak targets."""
        obs_n = self.obs_norm(batch.observations)
        next_n = self.obs_norm(batch.next_observations)
        alpha = self.log_alpha().detach().exp()
        actor_loss, logp = self.actor_loss(obs_n, alpha)
        alpha_loss = self.alpha_loss(logp) if self.config.auto_entropy else torch.zeros(())
        target = self.td_target(batch, next_n, alpha)
        q_data = self.critic(obs_n, batch.actions)
        critic_loss = critic_td_loss(q_data, target)
        loss = critic_loss + actor_loss + alpha_loss

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        polyak(self.critic_target, self.critic, self.config.tau)
        self.num_updates += 1
        with torch.no_grad():
            stats = torch.stack([loss, critic_loss, actor_loss, alpha, -logp.mean(),
                                 q_data.mean(), target.mean()]).tolist()
        keys = ("loss", "critic_loss", "actor_loss", "alpha", "entropy", "q_data", "td_target")
        return dict(zip(keys, stats))

    # ------------------------------------------------------------ acting

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions tanh(mu(s)), (B, A) float32 in [-1, 1], for (B, D) observations."""
        obs = observations_tensor(observations, self.obs_dim, "SAC")
        with torch.inference_mode():
            actions = self.actor.deterministic(self.obs_norm(obs))
        return actions.numpy().astype(np.float32, copy=False)

    def explore(self, observations: np.ndarray, generator: torch.Generator) -> np.ndarray:
        """Actions a ~ pi(.|s), (B, A) float32 in [-1, 1], noise drawn from `generator`."""
        return sample_actor(self.actor, self.obs_norm, observations, self.obs_dim, generator)

    # ------------------------------------------------------------ state

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, targets, temperature, obs statistics, Adam state, sampler RNG, counter."""
        return self._state.save(self.num_updates)

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        self.num_updates = self._state.load(state)

    def policy_state(self) -> dict[str, torch.Tensor]:
        """The acting part only (actor and observation statistics): what a behaviour policy ships."""
        return {k: v for k, v in self.state_dict().items() if k.startswith(POLICY_PREFIXES)}


POLICY_PREFIXES = ("actor.", "obs_norm.")
"""state_dict keys of the acting part (``SAC.policy_state``, ``BehaviourPolicy``)."""


def sample_actor(actor: TanhGaussianActor, obs_norm: ObsNormalizer, observations: np.ndarray,
                 obs_dim: int, generator: torch.Generator) -> np.ndarray:
    """Stochastic actions tanh(mu + sigma eps), (B, A) float32, for (B, D) observations."""
    obs = observations_tensor(observations, obs_dim, "SAC")
    with torch.inference_mode():
        mu, log_std = actor(obs_norm(obs))
        actions, _, _ = TanhGaussianActor.sample_from(mu, log_std, generator)
    return actions.numpy().astype(np.float32, copy=False)
