"""(e) Evaluation env steps/s, lockstep (our rollout) and gymnasium's SyncVectorEnv against one
env at a time; (f) dataset generation transitions/s per task family, and a Parquet read of a
1M-transition dataset into arrays against reading the same arrays from .npy.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np
import torch

from benchmarks.common import Report, interleaved
from opal_pipeline.data.schema import TransitionDataset, read_parquet, write_parquet
from opal_pipeline.data.tasks import get_task
from opal_pipeline.evaluation.rollouts import rollout_returns
from opal_pipeline.rl.registry import make_algorithm


def rate_guess(t: dict[str, float], steps: int) -> float:
    return steps / t["lockstep"]


def _one_at_a_time(make_env, policy, episodes: int, seed: int, max_steps: int) -> int:
    steps = 0
    for e in range(episodes):
        env = make_env(None)
        obs, _ = env.reset(seed=seed + e)
        for _ in range(max_steps):
            obs, _, term, trunc, _ = env.step(policy(np.asarray(obs, dtype=np.float32)[None])[0])
            steps += 1
            if term or trunc:
                break
        env.close()
    return steps


def _sync_vector(make_env, policy, episodes: int, seed: int, max_steps: int) -> int:
    envs = gymnasium.vector.SyncVectorEnv([lambda: make_env(None) for _ in range(episodes)],
                                          autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP)
    obs, _ = envs.reset(seed=[seed + e for e in range(episodes)])
    for _ in range(max_steps):
        obs, *_ = envs.step(policy(np.asarray(obs, dtype=np.float32)))
    envs.close()
    return episodes * max_steps


class _Kept(gymnasium.Wrapper):
    """A pre-built env whose close() is a no-op, so construction stays out of the step timing."""

    def close(self) -> None:
        pass


def _prebuilt(make_env, n: int):
    envs = [_Kept(make_env(None)) for _ in range(n)]
    counter = iter(range(10 ** 9))
    return lambda seed: envs[next(counter) % n]


def evaluation(report: Report, quick: bool) -> None:
    torch.set_num_threads(1)  # as the evaluate stage runs (execute_node sets node.threads)
    tasks = ("maze2d-umaze",) if quick else ("maze2d-umaze", "halfcheetah-random")
    episodes = 10 if quick else 50
    for name in tasks:
        task = get_task(name)
        probe = task.make_env(None)
        obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
        probe.close()
        policy = make_algorithm("awr", obs_dim, act_dim, {}, seed=0).act
        max_steps = 100 if quick else 300
        steps = episodes * max_steps  # all run to max_steps (no terminal states in these tasks' evaluation)
        t0 = time.perf_counter()
        make_env = _prebuilt(task.make_env, episodes)
        build = (time.perf_counter() - t0) / episodes
        t = interleaved({
            "lockstep": lambda: rollout_returns(make_env, policy, episodes, 0, max_steps),
            "sync_vector": lambda: _sync_vector(make_env, policy, episodes, 0, max_steps),
            "one_at_a_time": lambda: _one_at_a_time(make_env, policy, episodes, 0, max_steps),
        }, 2)
        report.note(f"eval {name}: building one env takes {build * 1e3:.0f} ms "
                    f"(= {build * rate_guess(t, steps):.0f} env steps of lockstep rollout)")
        rate = {k: steps / v for k, v in t.items()}
        report.add(f"eval.{name}.lockstep_vs_one_at_a_time", rate["lockstep"] / rate["one_at_a_time"],
                   f"({episodes} episodes x {max_steps} steps: lockstep {rate['lockstep']:.0f}, SyncVectorEnv "
                   f"{rate['sync_vector']:.0f}, one at a time {rate['one_at_a_time']:.0f} env steps/s)")
        report.add(f"eval.{name}.lockstep_vs_sync_vector", rate["lockstep"] / rate["sync_vector"])


def _maze_env_rebuilt_each_time(maze: str):
    """A maze eval env as it was built before the compiled model was shared: a whole
    gymnasium-robotics PointMazeEnv (MJCF written and compiled) per env."""
    from opal_pipeline.data.maze2d import get_maze, make_point_maze

    env = make_point_maze(get_maze(maze))
    env.close()
    return env.model, env.data


def maze_env_build(report: Report, quick: bool) -> None:
    """Building the 50 eval envs of a maze evaluate stage: shared compiled model vs one each."""
    from opal_pipeline.data.maze2d import Maze2dEvalEnv

    n = 10 if quick else 50
    Maze2dEvalEnv("umaze")  # the shared model is compiled once per process, as in a stage
    t = interleaved({
        "rebuilt": lambda: [_maze_env_rebuilt_each_time("umaze") for _ in range(n)],
        "shared": lambda: [Maze2dEvalEnv("umaze") for _ in range(n)],
    }, 3)
    report.add("eval.maze2d-umaze.shared_model_vs_rebuilt_env", t["rebuilt"] / t["shared"],
               f"({n} eval envs: {t['shared'] * 1e3:.1f} ms sharing one compiled MjModel, "
               f"{t['rebuilt'] * 1e3:.0f} ms building a PointMazeEnv each as before)")


def generation(report: Report, quick: bool) -> None:
    steps = 5000 if quick else 50000
    names = ("maze2d-umaze", "halfcheetah-random", "cartpole-balance") if not quick else ("maze2d-umaze", "cartpole-balance")
    for name in names:
        task = get_task(name)
        t0 = time.perf_counter()
        data = task.generate(steps, 0, 0.5)
        dt = time.perf_counter() - t0
        report.note(f"generate {task.family:8s} ({name}): {len(data) / dt:,.0f} transitions/s "
                    f"({len(data)} in {dt:.1f} s)")


def _synthetic(n: int, obs_dim: int = 17, act_dim: int = 6) -> TransitionDataset:
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((n + 1, obs_dim), dtype=np.float32)
    timeouts = (np.arange(n) % 1000) == 999
    return TransitionDataset(observations=obs[:-1], actions=rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
                             next_observations=obs[1:], terminals=np.zeros(n, bool), timeouts=timeouts, segment_ids=np.arange(n) // 1000,
                             episode_ids=np.arange(n) // 1000, gt_rewards=rng.standard_normal(n, dtype=np.float32))


def parquet_io(report: Report, quick: bool) -> None:
    n = 200_000 if quick else 1_000_000
    data = _synthetic(n)
    with tempfile.TemporaryDirectory() as tmp:
        path, npz = Path(tmp) / "d.parquet", Path(tmp) / "d.npz"
        t0 = time.perf_counter()
        write_parquet(data, path)
        t_write = time.perf_counter() - t0
        np.savez(npz, **{k: getattr(data, k) for k in ("observations", "actions", "next_observations",
                                                         "terminals", "timeouts", "episode_ids", "gt_rewards")})

        def read_npz():
            with np.load(npz) as z:
                return {k: z[k] for k in z.files}

        small = Path(tmp) / "small.parquet"
        write_parquet(_synthetic(n // 10), small)
        t = interleaved({"parquet": lambda: read_parquet(path), "npz": read_npz,
                         "parquet_tenth": lambda: read_parquet(small)}, 3)
        report.add("data.parquet_read_vs_npz", t["npz"] / t["parquet"],
                   f"({n:,} transitions (obs 17, act 6): Parquet+validate {t['parquet']:.2f} s = "
                   f"{n / t['parquet'] / 1e6:.1f} M transitions/s, uncompressed .npz {t['npz']:.2f} s; "
                   f"Parquet file {path.stat().st_size / 2**20:.0f} MiB written in {t_write:.1f} s)")
        report.add("data.parquet_read.linearity", (t["parquet_tenth"] * 10) / t["parquet"],
                   f"(time per transition reading {n // 10:,} / reading {n:,}: {t['parquet_tenth']:.3f} s "
                   f"vs {t['parquet']:.2f} s; 1.0 = linear)")


def run(report: Report, quick: bool) -> None:
    evaluation(report, quick)
    maze_env_build(report, quick)
    generation(report, quick)
    parquet_io(report, quick)
