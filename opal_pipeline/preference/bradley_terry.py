"""Bradley-Terry maths on snippet returns.

A label y is P(right snippet preferred): 1.0 right, 0.0 left, 0.5 equal.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def preference_logits(left_returns: torch.Tensor, right_returns: torch.Tensor) -> torch.Tensor:
    """logit of P(right > left) = R(right) - R(left); any matching shapes, e.g. (M, B)."""
    return right_returns - left_returns


def bradley_terry_loss(left_returns: torch.Tensor, right_returns: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of the labels under Bradley-Terry; returns (M, B), labels (M, B) or (B,)."""
    logits = preference_logits(left_returns, right_returns)
    return F.binary_cross_entropy_with_logits(logits, labels.expand_as(logits))


def preference_probabilities(left_returns: np.ndarray, right_returns: np.ndarray, beta: float = 1.0) -> np.ndarray:
    """P(right > left) = sigmoid(beta (R_right - R_left)), elementwise, e.g. (P, M)."""
    z = beta * (np.asarray(right_returns, dtype=np.float64) - np.asarray(left_returns, dtype=np.float64))
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # a sigmoid that never overflows
