"""The d3rlpy 2.8.1 peer for the offline-RL benchmark, in its own virtual environment.

d3rlpy 2.8.1 pins gymnasium 1.0.0, which breaks gymnasium-robotics, so it cannot share
opal-pipe's environment. This script (plain Python, stdlib only at the top) does two jobs:

    python benchmarks/peer_d3rlpy.py --setup
        builds benchmarks/.venv-d3rlpy: torch==2.13.0 FIRST (the local CPU wheel; pip never
        resolves an open torch range to a CUDA build), then d3rlpy==2.8.1.
    benchmarks/.venv-d3rlpy/bin/python benchmarks/peer_d3rlpy.py --run DATA.npz ALGO ...
        (what benchmarks/run.py calls) times d3rlpy's update on the arrays in DATA.npz and
        prints one JSON line {"algo", "cpu_rate", "wall_rate", "updates"}.

Equal settings to opal-pipe's side: batch 256, every network (256, 256) (the VAEs of BCQ and
BEAR (750, 750), as ours), the same sampled-action counts, CPU, the same torch threads.
Minibatches are drawn before timing, as opal_pipeline.rl.benchmark does, and the rate is
updates per process-CPU-second (wall rate printed too).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
VENV = HERE / ".venv-d3rlpy"
PYTHON = VENV / "bin" / "python"
# opal-pipe name -> d3rlpy algorithm (AWAC is d3rlpy's nearest to AWR)
PEERS = {"awr": "AWAC", "bc": "BC", "bcq": "BCQ", "bear": "BEAR", "cql": "CQL", "iql": "IQL"}


def setup() -> None:
    if not PYTHON.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    pip = [str(PYTHON), "-m", "pip", "install", "--quiet"]
    subprocess.run([*pip, "torch==2.13.0"], check=True)  # first and pinned
    subprocess.run([*pip, "d3rlpy==2.8.1", "torch==2.13.0"], check=True)
    subprocess.run([str(PYTHON), "-c", "import d3rlpy, torch; print('peer ready: d3rlpy', d3rlpy.__version__, "
                    "'torch', torch.__version__)"], check=True)


def available() -> bool:
    return PYTHON.exists() and subprocess.run([str(PYTHON), "-c", "import d3rlpy"], capture_output=True).returncode == 0


def _make(name: str, batch_size: int):
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    enc = VectorEncoderFactory([256, 256])
    vae = VectorEncoderFactory([750, 750])
    algos = d3rlpy.algos
    if name == "AWAC":
        return algos.AWACConfig(batch_size=batch_size, actor_encoder_factory=enc, critic_encoder_factory=enc)
    if name == "BC":
        return algos.BCConfig(batch_size=batch_size, encoder_factory=enc, policy_type="deterministic")
    if name == "BCQ":
        return algos.BCQConfig(batch_size=batch_size, actor_encoder_factory=enc, critic_encoder_factory=enc,
                               imitator_encoder_factory=vae, n_action_samples=10)
    if name == "BEAR":
        return algos.BEARConfig(batch_size=batch_size, actor_encoder_factory=enc, critic_encoder_factory=enc,
                                imitator_encoder_factory=vae, n_target_samples=10, n_mmd_action_samples=5)
    if name == "CQL":
        return algos.CQLConfig(batch_size=batch_size, actor_encoder_factory=enc, critic_encoder_factory=enc,
                               conservative_weight=5.0, n_action_samples=10)
    if name == "IQL":
        return algos.IQLConfig(batch_size=batch_size, actor_encoder_factory=enc, critic_encoder_factory=enc,
                               value_encoder_factory=enc)
    raise ValueError(name)


def run(data_path: str, name: str, seconds: float, batch_size: int, threads: int) -> dict:
    import numpy as np
    import torch

    torch.set_num_threads(threads)
    import d3rlpy

    arrays = np.load(data_path)
    n = len(arrays["rewards"])
    timeouts = (np.arange(n) % 1000) == 999
    dataset = d3rlpy.dataset.MDPDataset(arrays["observations"], arrays["actions"], arrays["rewards"],
                                        arrays["terminals"].astype(np.float32), timeouts=timeouts)
    algo = _make(name, batch_size).create(device="cpu:0")
    algo.build_with_dataset(dataset)
    batches = [dataset.sample_transition_batch(batch_size) for _ in range(8)]
    for batch in batches[:3]:
        algo.update(batch)
    count, wall, cpu = 0, time.perf_counter(), time.process_time()
    while time.process_time() - cpu < seconds:
        algo.update(batches[count % len(batches)])
        count += 1
    return {"algo": name, "cpu_rate": count / (time.process_time() - cpu),
            "wall_rate": count / (time.perf_counter() - wall), "updates": count}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--setup", action="store_true", help="build benchmarks/.venv-d3rlpy")
    parser.add_argument("--run", nargs=2, metavar=("DATA_NPZ", "ALGO"), help="time one d3rlpy algorithm")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.setup:
        setup()
    if args.run:
        os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
        print(json.dumps(run(args.run[0], args.run[1], args.seconds, args.batch_size, args.threads)), flush=True)
    if not args.setup and not args.run:
        parser.print_help()


if __name__ == "__main__":
    main()
