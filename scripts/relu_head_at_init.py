"""Is a ReLU dropout reward head dead before it has seen a label? Each seed's initial network.

The reward stage seeds its network from `derive_seed("reward", seed)` (orchestration/dag.py's
Node.seed): the same for every task of one observation size. This builds each seed's initial
dropout reward net with a workflow's reward settings, as the reward stage does, and prints the
share of states whose mask-free reward (the relabel stage's) is exactly 0. States are standard
normal: the network standardises its input by the data's mean and std, so this stands for
standardised data, not any one dataset's states.

    python scripts/relu_head_at_init.py workflows/table2-umaze.yaml --obs-dims 4 11 17
"""

from __future__ import annotations

import argparse

import torch

from opal_pipeline.config.schema import RewardConfig
from opal_pipeline.config.workflow import load_sweep
from opal_pipeline.preference.dead_head import zero_share
from opal_pipeline.preference.reward_models import make_reward_model
from opal_pipeline.store.keys import derive_seed


def zero_share_at_init(obs_dim: int, seed: int, reward: RewardConfig, states: torch.Tensor) -> float:
    """Share of `states` (N, obs_dim) whose initial mask-free reward is exactly 0."""
    model = make_reward_model("dropout", obs_dim, tuple(reward.hidden_sizes), 1, reward.dropout,
                              reward.dropout_passes, derive_seed("reward", seed), torch.zeros(obs_dim),
                              torch.ones(obs_dim), reward.dropout_mask, "relu")
    return zero_share(model, states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("workflow")
    parser.add_argument("--obs-dims", type=int, nargs="+", default=[4, 11, 17],
                        help="observation sizes (maze2d 4, Hopper 11, HalfCheetah and Walker2d 17)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--states", type=int, default=20_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    reward = load_sweep(args.workflow, []).experiments()[0].settings.reward
    print(f"{args.workflow}: hidden {list(reward.hidden_sizes)}, dropout {reward.dropout}, ReLU head; "
          f"share of {args.states:,} standard-normal states with reward 0 at initialisation\n")
    print("| obs size | " + " | ".join(f"seed {s}" for s in args.seeds) + " |")
    print("|---|" + "---|" * len(args.seeds))
    for obs_dim in args.obs_dims:
        states = torch.randn(args.states, obs_dim, generator=torch.Generator().manual_seed(0))
        shares = [zero_share_at_init(obs_dim, s, reward, states) for s in args.seeds]
        print(f"| {obs_dim} | " + " | ".join(f"{v:.2f}" for v in shares) + " |")


if __name__ == "__main__":
    main()
