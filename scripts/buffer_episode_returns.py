"""The episodes an offline RL policy trains on: their ground-truth returns, in buffer order.

A zero or constant reward turns AWR into behaviour cloning of its replay buffer (every
advantage is 0, so every weight is 1), so what Table 1's Avg and Zero columns can reach is set by
the episodes in that buffer. This prints them for a dataset Parquet (columns `episode_ids`,
`gt_rewards`), restricted to its last `--buffer` transitions as the authors' AWR is
(`rl.replay_buffer`, docs/protocol.md):

    python scripts/buffer_episode_returns.py \
        opal_pipeline/data/behaviour_policies/halfcheetah/medium-replay.parquet --buffer 50000

Output: one line of per-episode returns (rounded; an episode the buffer cuts counts its part),
then their mean, median and how many lie above each of `--thresholds`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from opal_pipeline.data.d4rl_recipes import episode_returns
from opal_pipeline.data.schema import read_parquet
from opal_pipeline.rl.replay import last_transitions


def buffer_episode_returns(path: Path, buffer: int | None) -> np.ndarray:
    """(episodes,) ground-truth returns, in buffer order, of the last `buffer` rows of `path`
    (all rows if None): the selection `rl.replay_buffer` trains on."""
    data = read_parquet(path)
    if not data.has_truth:
        raise SystemExit(f"{path}: no gt_rewards column; expected a dataset with a ground-truth reward")
    return episode_returns(last_transitions(data, buffer))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="a dataset Parquet with episode_ids and gt_rewards")
    parser.add_argument("--buffer", type=int, default=None, help="keep the last N transitions (the RL buffer)")
    parser.add_argument("--thresholds", type=float, nargs="*", default=[500.0, 2000.0])
    args = parser.parse_args()
    returns = buffer_episode_returns(args.dataset, args.buffer)
    print(f"{args.dataset} (last {args.buffer or 'all'} transitions): {len(returns)} episodes")
    print("returns in buffer order:", np.round(returns).astype(int).tolist())
    above = ", ".join(f"{(returns > t).sum()} above {t:g}" for t in args.thresholds)
    print(f"mean {returns.mean():.1f}, median {np.median(returns):.1f}; {above}")


if __name__ == "__main__":
    main()
