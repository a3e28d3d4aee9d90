"""Updates per second of the registered algorithms on synthetic minibatches.

    python -m opal_pipeline.rl.benchmark [names...] [--threads 1] [--seconds 10]
        [--obs-dim 17] [--act-dim 6] [--batch-size 256]

Defaults are HalfCheetah's sizes at batch 256, one torch thread. The rate is updates per
second of process CPU time (close to wall time on an idle machine, and less disturbed by
other processes on a shared one); wall time is printed too.
"""

from __future__ import annotations

import argparse
import time

import torch

from opal_pipeline.rl.base import Batch, DatasetTensors
from opal_pipeline.rl.registry import ALGORITHMS, make_algorithm


def synthetic_batches(
    n: int, batch_size: int, obs_dim: int, act_dim: int, seed: int = 0
) -> list[Batch]:
    """`n` random minibatches (1% terminals, AWR's extras included)."""
    gen = torch.Generator().manual_seed(seed)
    return [
        Batch(
            observations=torch.randn(batch_size, obs_dim, generator=gen),
            actions=torch.rand(batch_size, act_dim, generator=gen) * 2 - 1,
            rewards=torch.randn(batch_size, generator=gen),
            next_observations=torch.randn(batch_size, obs_dim, generator=gen),
            terminals=(torch.rand(batch_size, generator=gen) < 0.01).float(),
            extras={"returns": torch.randn(batch_size, generator=gen),
                    "advantages": torch.randn(batch_size, generator=gen)},
        )
        for _ in range(n)
    ]


def updates_per_second(
    name: str, *, seconds: float = 10.0, batch_size: int = 256, obs_dim: int = 17, act_dim: int = 6,
) -> tuple[float, float, int]:
    """(updates per CPU-second, updates per wall-second, updates run) of algorithm `name`."""
    algo = make_algorithm(name, obs_dim, act_dim, {}, seed=0)
    batches = synthetic_batches(8, batch_size, obs_dim, act_dim)
    algo.prepare(DatasetTensors(  # fits normalisers; AWR's extras come with the batches
        observations=torch.cat([b.observations for b in batches]),
        actions=torch.cat([b.actions for b in batches]),
        rewards=torch.cat([b.rewards for b in batches]),
        next_observations=torch.cat([b.next_observations for b in batches]),
        terminals=torch.zeros(8 * batch_size, dtype=torch.bool),
        timeouts=torch.arange(8 * batch_size) % batch_size == batch_size - 1,
        episode_ends=torch.arange(8 * batch_size) % batch_size == batch_size - 1,
        next_is_following=torch.zeros(8 * batch_size, dtype=torch.bool),
    ))
    for batch in batches[:3]:  # warm-up
        algo.update(batch)
    count, wall, cpu = 0, time.perf_counter(), time.process_time()
    while time.process_time() - cpu < seconds:
        algo.update(batches[count % len(batches)])
        count += 1
    return count / (time.process_time() - cpu), count / (time.perf_counter() - wall), count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=sorted(ALGORITHMS))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for name in args.names:
        cpu_rate, wall_rate, count = updates_per_second(
            name, seconds=args.seconds, batch_size=args.batch_size, obs_dim=args.obs_dim,
            act_dim=args.act_dim,
        )
        print(f"{name:6s} {cpu_rate:7.1f} updates/CPU-s  {wall_rate:7.1f} updates/wall-s  "
              f"({count} updates, batch {args.batch_size}, {args.threads} thread(s))", flush=True)


if __name__ == "__main__":
    main()
