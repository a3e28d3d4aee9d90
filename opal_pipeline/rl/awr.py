"""Advantage-Weighted Regression (Peng et al. 2019), run offline on a fixed dataset.

OPAL's main policy optimiser (paper Sec. 5 and appendix B). Two regressions:

    value:   min_V  E_D[ 1/2 (G_t - V(s_t))^2 ]                       G = TD(lambda) return
    policy:  max_pi E_D[ log pi(a_t|s_t) * min(exp(A_t / beta), w_max) ]  A_t = G_t - V(s_t)

As in Peng et al.'s reference code, the returns G are recomputed over the whole dataset with
the current value function, the advantages use the same V and are standardised over the whole
dataset (``normalize_advantages``), and the weights are clipped at ``weight_clip`` (20).
Offline adaptation: instead of alternating 200 value steps and 1000 policy steps per
iteration, every ``update`` takes one value step and one policy step on the same minibatch,
and ``prepare`` (the dataset-wide refresh of G and A) runs every ``refresh_period`` updates
(default 1000, one of Peng's iterations). Adam replaces SGD with momentum.

With all-zero rewards G = 0 and, once V has fit, A = 0, so every weight is exp(0) = 1 and the
policy loss is behaviour cloning (paper appendix B); ``bc.py`` is that limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from opal_pipeline.rl.base import (
    Batch,
    DatasetTensors,
    check_positive,
    check_state_keys,
    check_unit_interval,
    load_optimizer_tensors,
    module_from_tensors,
    module_tensors,
    optimizer_tensors,
)
from opal_pipeline.rl.nets import GaussianPolicy, ObsNormalizer, deterministic_act, mlp, mlp_inference
from opal_pipeline.rl.returns import dataset_values, td_lambda_returns

ADV_EPS = 1e-5


@dataclass(frozen=True)
class AWRConfig:
    """Hyper-parameters of AWR; defaults follow Peng et al. 2019 / the OPAL paper."""

    gamma: float = 0.99
    """Discount factor."""
    td_lambda: float = 0.95
    """Lambda of the TD(lambda) returns used as value targets and advantages."""
    temperature: float = 1.0
    """Temperature beta in exp(A / beta); smaller is greedier."""
    weight_clip: float = 20.0
    """Upper clip on the advantage weights exp(A / beta)."""
    normalize_advantages: bool = True
    """Standardise advantages over the whole dataset at each refresh (Peng et al.'s code does)."""
    policy_lr: float = 3e-4
    """Adam learning rate of the policy."""
    value_lr: float = 3e-4
    """Adam learning rate of the value function."""
    policy_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the policy MLP (ReLU)."""
    value_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the value MLP (ReLU)."""
    action_std: float = 0.2
    """Std of the Gaussian policy (fixed, or the initial value when learn_std)."""
    learn_std: bool = False
    """Learn a state-independent log-std instead of keeping action_std fixed."""
    normalize_observations: bool = True
    """Standardise observations with dataset mean/std, fitted at the first prepare()."""
    refresh_period: int = 1000
    """Recompute returns and advantages over the whole dataset every this many updates (0 = once)."""

    def __post_init__(self) -> None:
        check_unit_interval("AWRConfig", gamma=self.gamma, td_lambda=self.td_lambda)
        check_positive(
            "AWRConfig", temperature=self.temperature, weight_clip=self.weight_clip,
            policy_lr=self.policy_lr, value_lr=self.value_lr, action_std=self.action_std,
        )
        if self.refresh_period < 0:
            raise ValueError(f"AWRConfig: 'refresh_period' must be >= 0 (got {self.refresh_period})")
        for name in ("policy_hidden", "value_hidden"):
            sizes = getattr(self, name)
            if not isinstance(sizes, tuple) or not all(isinstance(s, int) and s > 0 for s in sizes):
                raise ValueError(f"AWRConfig: '{name}' must be a tuple of positive ints (got {sizes!r})")


class AWR:
    """Offline AWR: Gaussian policy and value MLPs, one Adam with two parameter groups."""

    DEVICES = ("cpu", "cuda")  # see rl/device.py
    device = torch.device("cpu")

    def __init__(self, obs_dim: int, act_dim: int, config: AWRConfig, seed: int) -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.refresh_period = config.refresh_period
        gen = torch.Generator().manual_seed(seed)
        self.obs_norm = ObsNormalizer(obs_dim)
        self.policy = GaussianPolicy(
            obs_dim, act_dim, config.policy_hidden, config.action_std, config.learn_std, gen
        )
        self.value = mlp(obs_dim, config.value_hidden, 1, gen)
        self.optimizer = torch.optim.Adam(
            [
                {"params": list(self.value.parameters()), "lr": config.value_lr},
                {"params": list(self.policy.parameters()), "lr": config.policy_lr},
            ],
            fused=True,  # one kernel over all parameters: ~3x faster than foreach on CPU
        )
        self.num_updates = 0
        self._log_clip = math.log(config.weight_clip)

    # ------------------------------------------------------------ dataset-level refresh

    def _values(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, D) raw observations -> (B,) V(s), on the CPU."""
        if self.device.type == "cpu":
            return mlp_inference(self.value, self.obs_norm(obs)).squeeze(-1)
        return self.value(self.obs_norm(obs.to(self.device))).squeeze(-1).cpu()

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """TD(lambda) returns and (standardised) advantages over all N rows, each (N,) float32."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        values, next_values = dataset_values(
            self._values, data.observations, data.next_observations,
            data.next_is_following, data.terminals,
        )
        returns = td_lambda_returns(
            data.rewards.numpy(), values, next_values, data.terminals.numpy(),
            data.episode_ends.numpy(), self.config.gamma, self.config.td_lambda,
        )
        advantages = returns.astype(np.float64) - values
        if self.config.normalize_advantages:
            advantages = (advantages - advantages.mean()) / (advantages.std() + ADV_EPS)
        return {
            "returns": torch.from_numpy(returns),
            "advantages": torch.from_numpy(advantages.astype(np.float32)),
        }

    # ------------------------------------------------------------ losses

    def value_loss(self, obs_n: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        """1/2 mean (G - V(s))^2 for (B, D) normalised obs and (B,) returns."""
        return 0.5 * (returns - self.value(obs_n).squeeze(-1)).pow(2).mean()

    def advantage_weights(self, advantages: torch.Tensor) -> torch.Tensor:
        """(B,) min(exp(A / beta), weight_clip), computed without overflow."""
        return torch.exp((advantages / self.config.temperature).clamp_max(self._log_clip))

    def policy_loss(
        self, obs_n: torch.Tensor, actions: torch.Tensor, weights: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(-mean w * log pi(a|s), mean action (B, A)) for (B, D) obs, (B, A) actions, (B,) w."""
        logp, mean = self.policy.log_prob(obs_n, actions.clamp(-1.0, 1.0))
        return -(weights * logp).mean(), mean

    # ------------------------------------------------------------ the step

    def update(self, batch: Batch) -> dict[str, float]:
        """One value step and one policy step on `batch` (needs extras 'returns', 'advantages')."""
        try:
            returns, advantages = batch.extras["returns"], batch.extras["advantages"]
        except KeyError:
            raise KeyError(
                "AWR.update needs batch.extras['returns'] and ['advantages']: "
                "call prepare(data) first (train() does)"
            ) from None
        obs_n = self.obs_norm(batch.observations)
        value_loss = self.value_loss(obs_n, returns)
        weights = self.advantage_weights(advantages)
        policy_loss, mean = self.policy_loss(obs_n, batch.actions, weights)
        loss = value_loss + policy_loss
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.num_updates += 1
        with torch.no_grad():
            stats = torch.stack([
                loss, value_loss, policy_loss, weights.mean(),
                (weights >= self.config.weight_clip * (1 - 1e-6)).float().mean(),
                (mean - batch.actions).pow(2).mean(), returns.mean(),
            ]).tolist()
        keys = ("loss", "value_loss", "policy_loss", "weight_mean", "weight_clip_frac",
                "action_mse", "returns_mean")
        return dict(zip(keys, stats))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic mean actions (B, A) float32 in [-1, 1] for (B, D) observations."""
        return deterministic_act(self.policy, self.obs_norm, observations, self.obs_dim, "AWR")

    # ------------------------------------------------------------ state

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, obs statistics, Adam state and the update counter, as flat tensors."""
        return {
            **module_tensors("obs_norm", self.obs_norm),
            **module_tensors("policy", self.policy),
            **module_tensors("value", self.value),
            **optimizer_tensors("optimizer", self.optimizer),
            "num_updates": torch.tensor(self.num_updates, dtype=torch.int64),
        }

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        expected = {
            **module_tensors("obs_norm", self.obs_norm),
            **module_tensors("policy", self.policy),
            **module_tensors("value", self.value),
            "num_updates": torch.tensor(0),
        }
        non_optim = {k: v for k, v in state.items() if not k.startswith("optimizer.")}
        check_state_keys("AWR", non_optim, expected)
        for prefix, module in (("obs_norm", self.obs_norm), ("policy", self.policy),
                               ("value", self.value)):
            module_from_tensors(prefix, module, state)
        load_optimizer_tensors("optimizer", self.optimizer, state)
        self.num_updates = int(state["num_updates"])
