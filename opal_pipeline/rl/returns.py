"""Discounted TD(lambda) returns over a flat transition dataset, vectorised.

The recursion, for row t of a flat dataset in time order, is

    G_t = r_t + gamma * ((1 - lam) * V(s'_t) + lam * G_{t+1})   inside a run,
    G_t = r_t + gamma * V(s'_t)                                   at a cut (run ends, no terminal),
    G_t = r_t                                                     at a terminal,

which is the GAE form  G_t = V(s_t) + A_t  with
    delta_t = r_t + gamma * (1 - terminal_t) * V(s'_t) - V(s_t),
    A_t     = delta_t + gamma * lam * (1 - break_t) * A_{t+1},   break_t = cut_t or terminal_t.
(The two agree when s'_t = s_{t+1} inside a run, which holds for every contiguous dataset.)

What counts as a cut. Only the end of a physical episode (``episode_ids`` changes, or the last
row) breaks the recursion. ``timeouts`` do NOT: in the maze datasets the whole file is one
continuing episode of 1M steps and a timeout only marks that the *behaviour* policy picked a new
waypoint goal; the dynamics continue and the reward being learned (a held-out goal) does not
know about waypoints, so the lambda-return runs straight through. Datasets whose time limit
really resets the simulator give the next row a new ``episode_id`` (see data/schema.py), so
their ends are cuts and get the bootstrap from V(s'_t).

Cost: one ``scipy.signal.lfilter`` over all N rows (C speed) plus O(N) numpy; no Python loop
per row or per episode. The filter runs without resets and each row's tail beyond its run is
subtracted afterwards:  A_t = Y_t - (gamma*lam)^(e_t + 1 - t) * Y_{e_t + 1},  where Y is the
unreset discounted sum of deltas and e_t the last row of t's run. In float64 the subtraction
loses nothing measurable (|Y| <= max|delta| / (1 - gamma*lam)).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch


def td_lambda_returns(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminals: np.ndarray,
    cuts: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """TD(lambda) returns G, shape (N,) float32, for a flat dataset in time order.

    rewards: (N,) reward r_t.  values: (N,) V(s_t).  next_values: (N,) V(s'_t) (ignored at
    terminals, so any finite value there is fine).  terminals: (N,) bool, s'_t is terminal.
    cuts: (N,) bool, the run ends after row t (last row of an episode); the last row must be a
    cut or a terminal.  gamma, lam: discount and lambda in [0, 1].
    """
    n = rewards.shape[0]
    for name, arr in (("values", values), ("next_values", next_values),
                      ("terminals", terminals), ("cuts", cuts)):
        if arr.shape != (n,):
            raise ValueError(f"td_lambda_returns: '{name}' has shape {arr.shape}; expected ({n},)")
    if not 0.0 <= gamma <= 1.0 or not 0.0 <= lam <= 1.0:
        raise ValueError(f"td_lambda_returns: gamma={gamma}, lam={lam}; both must lie in [0, 1]")
    if n == 0:
        return np.zeros(0, dtype=np.float32)
    terminals = terminals.astype(bool, copy=False)
    breaks = terminals | cuts.astype(bool, copy=False)
    if not breaks[-1]:
        raise ValueError("td_lambda_returns: the last row must be a cut or a terminal")

    v = values.astype(np.float64)
    deltas = rewards.astype(np.float64) + gamma * np.where(terminals, 0.0, next_values) - v
    a = gamma * lam
    # imported here, not at the top: scipy.signal takes 1-2 s to import, and every process that
    # reads a workflow imports this module (config/protocols -> rl/awr), most never call this
    from scipy.signal import lfilter
    # Unreset backward discounted sum Y_t = delta_t + a * Y_{t+1}, with Y_N = 0.
    y = np.empty(n + 1, dtype=np.float64)
    y[:n] = lfilter([1.0], [1.0, -a], deltas[::-1])[::-1]
    y[n] = 0.0
    break_rows = np.flatnonzero(breaks)
    run_end = break_rows[np.searchsorted(break_rows, np.arange(n))]  # e_t >= t
    with np.errstate(under="ignore"):
        tail = np.power(a, (run_end + 1 - np.arange(n)).astype(np.float64))
    advantages = y[:n] - tail * y[run_end + 1]
    return (advantages + v).astype(np.float32)


@torch.inference_mode()
def dataset_values(
    value_fn: Callable[[torch.Tensor], torch.Tensor],
    observations: torch.Tensor,
    next_observations: torch.Tensor,
    next_is_following: torch.Tensor,
    terminals: torch.Tensor,
    chunk_size: int = 1024,
) -> tuple[np.ndarray, np.ndarray]:
    """V(s_t) and V(s'_t) over a whole dataset, as two (N,) float64 arrays.

    value_fn maps (B, D) float32 observations to (B,) values. observations, next_observations:
    (N, D) float32. next_is_following: (N,) bool, next_observations[t] equals observations[t+1],
    so V(s'_t) is read from V(s_{t+1}) instead of a second forward pass (one forward per row in
    a contiguous dataset, not two). terminals: (N,) bool; V(s'_t) there is unused and set to 0.
    """
    n = observations.shape[0]

    def forward(x: torch.Tensor) -> torch.Tensor:
        out = torch.empty(x.shape[0], dtype=torch.float32)
        for start in range(0, x.shape[0], chunk_size):
            out[start:start + chunk_size] = value_fn(x[start:start + chunk_size]).reshape(-1)
        return out

    values = forward(observations)
    next_values = torch.zeros(n, dtype=torch.float32)
    next_values[:-1] = values[1:]
    need = ~next_is_following & ~terminals
    rows = torch.nonzero(need).reshape(-1)
    if rows.numel() > 0:
        next_values[rows] = forward(next_observations[rows])
    next_values[terminals] = 0.0
    return values.double().numpy(), next_values.double().numpy()
