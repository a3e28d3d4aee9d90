"""Fit a reward model to labelled snippet pairs by Bradley-Terry maximum likelihood."""

from __future__ import annotations

import numpy as np
import torch

from opal_pipeline.preference.bradley_terry import bradley_terry_loss


class PreferenceTrainer:
    """Adam on the Bradley-Terry loss; every member sees its own shuffle of the labels.

    `snippets` (S, L, D) holds every snippet state sequence; a labelled pair refers to two
    rows of it. One epoch is one pass over the labels in minibatches of `batch_size` pairs.
    """

    def __init__(self, model: torch.nn.Module, snippets: torch.Tensor, learning_rate: float,
                 weight_decay: float, batch_size: int, seed: int):
        self.model = model
        self.snippets = snippets
        self.batch_size = batch_size
        self.members = model.train_members
        self.optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate, weight_decay=weight_decay)
        self.rng = np.random.default_rng(seed)

    def epoch(self, left: np.ndarray, right: np.ndarray, labels: np.ndarray) -> float:
        """One pass over the labelled pairs (left, right: (K,) snippet rows; labels (K,)); mean loss."""
        k = len(labels)
        if k == 0:
            return float("nan")
        orders = np.stack([self.rng.permutation(k) for _ in range(self.members)])  # (M, K)
        losses = []
        for start in range(0, k, self.batch_size):
            idx = orders[:, start:start + self.batch_size]  # (M, B)
            states = torch.stack((self.snippets[left[idx]], self.snippets[right[idx]]), dim=2)  # (M, B, 2, L, D)
            m, b, _, length, d = states.shape
            rewards = self.model.member_rewards(states.reshape(m, b * 2, length, d)).reshape(m, b, 2, length)
            returns = rewards.sum(-1)
            loss = bradley_terry_loss(returns[..., 0], returns[..., 1], torch.as_tensor(labels[idx], dtype=torch.float32))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses.append(loss.item())
        return float(np.mean(losses))
