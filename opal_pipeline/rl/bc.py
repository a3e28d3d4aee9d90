"""Behaviour cloning: maximum likelihood of the dataset actions under the AWR policy.

It is what AWR becomes with all-zero rewards (every advantage weight is 1; paper appendix B),
so it shares AWR's Gaussian policy, observation normaliser and defaults. It ignores rewards.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from opal_pipeline.rl.base import (
    Batch,
    DatasetTensors,
    check_positive,
    check_state_keys,
    load_optimizer_tensors,
    module_from_tensors,
    module_tensors,
    optimizer_tensors,
)
from opal_pipeline.rl.nets import GaussianPolicy, ObsNormalizer, deterministic_act


@dataclass(frozen=True)
class BCConfig:
    """Hyper-parameters of behaviour cloning (same policy as AWRConfig's)."""

    lr: float = 3e-4
    """Adam learning rate of the policy."""
    policy_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the policy MLP (ReLU)."""
    action_std: float = 0.2
    """Std of the Gaussian policy (fixed, or the initial value when learn_std)."""
    learn_std: bool = False
    """Learn a state-independent log-std instead of keeping action_std fixed."""
    normalize_observations: bool = True
    """Standardise observations with dataset mean/std, fitted at the first prepare()."""

    def __post_init__(self) -> None:
        check_positive("BCConfig", lr=self.lr, action_std=self.action_std)
        sizes = self.policy_hidden
        if not isinstance(sizes, tuple) or not all(isinstance(s, int) and s > 0 for s in sizes):
            raise ValueError(f"BCConfig: 'policy_hidden' must be a tuple of positive ints (got {sizes!r})")


class BC:
    """Behaviour cloning with a Gaussian policy: loss = -mean log pi(a|s)."""

    refresh_period = 0

    DEVICES = ("cpu", "cuda")  # see rl/device.py
    device = torch.device("cpu")

    def __init__(self, obs_dim: int, act_dim: int, config: BCConfig, seed: int) -> None:
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        gen = torch.Generator().manual_seed(seed)
        self.obs_norm = ObsNormalizer(obs_dim)
        self.policy = GaussianPolicy(
            obs_dim, act_dim, config.policy_hidden, config.action_std, config.learn_std, gen
        )
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.lr, fused=True)
        self.num_updates = 0

    def prepare(self, data: DatasetTensors) -> dict[str, torch.Tensor]:
        """Fit the observation normaliser once; BC needs no per-transition fields."""
        self.obs_norm.fit_once(data.observations, self.config.normalize_observations)
        return {}

    def policy_loss(self, obs_n: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(-mean log pi(a|s), mean action (B, A)) for (B, D) normalised obs, (B, A) actions."""
        logp, mean = self.policy.log_prob(obs_n, actions.clamp(-1.0, 1.0))
        return -logp.mean(), mean

    def update(self, batch: Batch) -> dict[str, float]:
        """One policy step on `batch`."""
        loss, mean = self.policy_loss(self.obs_norm(batch.observations), batch.actions)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.num_updates += 1
        with torch.no_grad():
            stats = torch.stack([loss, (mean - batch.actions).pow(2).mean()]).tolist()
        return {"loss": stats[0], "policy_loss": stats[0], "action_mse": stats[1]}

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic mean actions (B, A) float32 in [-1, 1] for (B, D) observations."""
        return deterministic_act(self.policy, self.obs_norm, observations, self.obs_dim, "BC")

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Weights, obs statistics, Adam state and the update counter, as flat tensors."""
        return {
            **module_tensors("obs_norm", self.obs_norm),
            **module_tensors("policy", self.policy),
            **optimizer_tensors("optimizer", self.optimizer),
            "num_updates": torch.tensor(self.num_updates, dtype=torch.int64),
        }

    def load_state_dict(self, state: Mapping[str, torch.Tensor]) -> None:
        """Restore from state_dict(); ValueError on missing/unexpected keys or wrong shapes."""
        expected = {
            **module_tensors("obs_norm", self.obs_norm),
            **module_tensors("policy", self.policy),
            "num_updates": torch.tensor(0),
        }
        check_state_keys("BC", {k: v for k, v in state.items() if not k.startswith("optimizer.")},
                         expected)
        module_from_tensors("obs_norm", self.obs_norm, state)
        module_from_tensors("policy", self.policy, state)
        load_optimizer_tensors("optimizer", self.optimizer, state)
        self.num_updates = int(state["num_updates"])
