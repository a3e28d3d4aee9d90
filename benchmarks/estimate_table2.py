"""Does workflows/table2.yaml at paper scale fit in 12 hours on this machine?

    python benchmarks/estimate_table2.py [--workflow workflows/table2.yaml]

    python benchmarks/estimate_table2.py --paper-row   # one paper-scale row's stacked policy stage

Measures the unit cost of every stage at the workflow's sizes on small inputs (process CPU
time, which a busy machine disturbs less than wall time), slows the policies by what one
trainer per core loses to its neighbours (measured: trainers run at once), multiplies by the
work the workflow asks for, and packs the stages on the machine's cores (Ray runs one 1-thread stage
per core; equal policies run in rounds of one per core). With ``rl.batched_policies`` (default
true) and AWR, a task's policies are one stacked group (rl/stacked.py) on all cores, measured
as such (wall time of the stacked steps and the batched refresh). Prints the per-stage table,
the total, and what would fit in 12 hours.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from benchmarks.bench_stacked import StackedSteps, step_indices, synthetic_dataset  # noqa: E402
from benchmarks.bench_stacked import interleaved as interleaved_cpu  # noqa: E402
from benchmarks.common import best_time, cpu_count, loadavg  # noqa: E402
from opal_pipeline.config.workflow import load_sweep  # noqa: E402
from opal_pipeline.data.tasks import get_task  # noqa: E402
from opal_pipeline.evaluation.rollouts import rollout_returns  # noqa: E402
from opal_pipeline.preference.reward_models import make_reward_model  # noqa: E402
from opal_pipeline.rl.base import DatasetTensors  # noqa: E402
from opal_pipeline.rl.benchmark import updates_per_second  # noqa: E402
from opal_pipeline.rl.awr import PAPER_PARAMS  # noqa: E402
from opal_pipeline.rl.registry import make_algorithm, make_config  # noqa: E402
from opal_pipeline.rl.stacked import STACKABLE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def cpu_time(fn, repeats: int = 3) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        fn()
        best = min(best, time.process_time() - t)
    return best


def concurrent_rate(name: str, obs_dim: int, act_dim: int, batch_size: int, copies: int) -> float:
    """Mean updates per CPU-second of `copies` 1-thread trainers running at once, one process
    each, as Ray runs policies side by side: they share the caches and the memory bus."""
    cmd = [sys.executable, "-m", "opal_pipeline.rl.benchmark", name, "--seconds", "8", "--obs-dim",
           str(obs_dim), "--act-dim", str(act_dim), "--batch-size", str(batch_size)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT) for _ in range(copies)]
    rates = [float(proc.communicate()[0].split()[1]) for proc in procs]
    return sum(rates) / len(rates)


def cpu_best(fn, repeats: int) -> float:
    """Best-of process CPU time of one call (after a warm-up)."""
    return interleaved_cpu({"f": fn}, repeats)["f"]


def stacked_group_seconds(algo_name: str, params: dict, obs_dim: int, act_dim: int, policies: int,
                          rows: int, updates: int, threads: int, k: int = 30) -> tuple[float, str]:
    """Wall seconds of one stacked group of `policies` AWR policies (rl/stacked.py) over `rows`
    training rows for rl.updates = `updates` (iterations under AWR's alternating schedule), at
    `threads` torch threads: k measured steps (in the schedule's critic:actor proportion, best
    of 3; CPU time at 1 thread, wall at more) times the updates, plus the measured batched
    refresh (on min(rows, 100k) rows, scaled) times the refreshes (one per iteration + 1, see
    AWR.refresh_due)."""
    if algo_name != "awr":
        raise ValueError("the stacked estimate is measured for AWR only (the paper's Table 2)")
    config = make_config("awr", params)
    total = updates * config.updates_per_iteration
    refreshes = updates + 1 if config.alternating else 1 + (total - 1) // max(config.refresh_period, 1)
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        probe = min(rows, 100_000)
        data = synthetic_dataset(probe, obs_dim, act_dim)
        rewards = np.random.default_rng(1).standard_normal((policies, probe)).astype(np.float32)
        steps = StackedSteps(params, data, rewards, step_indices(params, k))
        timer = cpu_best if threads == 1 else best_time  # 1 thread: CPU time (robust to load)
        step = timer(steps, 3) / k
        refresh = timer(lambda: steps.stack.prepare(steps.data, steps.rewards), 2) * rows / probe
    finally:
        torch.set_num_threads(previous)
    seconds = total * step + refreshes * refresh
    return seconds, (f"{policies} stacked: {step * 1e3:.2f} ms per step x {total:,} steps + {refreshes} refreshes "
                     f"of {refresh:.2f} s over {rows:,} rows, {threads} thread(s)")


def paper_row(threads: int) -> None:
    """One Table 2 row at the paper's scale: maze2d-umaze (obs 4, act 2), 21 policies, 400 AWR
    iterations of 500 + 1000 steps, the 50,000-transition buffer, stacked."""
    print(f"load average {loadavg()}, {cpu_count()} CPUs")
    for t in sorted({1, threads}):
        seconds, detail = stacked_group_seconds("awr", PAPER_PARAMS, 4, 2, 21, 50_000, 400, t)
        print(f"paper row (maze2d-umaze, policy stage): {seconds / 60:.1f} min wall; {detail}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workflow", default=str(ROOT / "workflows" / "table2.yaml"))
    parser.add_argument("--hours", type=float, default=12.0)
    parser.add_argument("--paper-row", action="store_true",
                        help="only the stacked policy stage of one paper-scale Table 2 row (maze2d-umaze)")
    args = parser.parse_args()
    if args.paper_row:
        paper_row(cpu_count())
        return
    torch.set_num_threads(1)
    sweep = load_sweep(args.workflow)
    print(f"load average {loadavg()}, {cpu_count()} CPUs; workflow {args.workflow}")
    stages: dict[str, float] = {}  # core-seconds per stage kind, whole sweep
    policy_jobs: list[tuple[int, float]] = []  # (policies, seconds each) per task
    for task_name in sweep.tasks:
        task = get_task(task_name)
        s = sweep.settings[task_name]
        probe = task.make_env(None)
        obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
        probe.close()
        n = s.dataset.steps
        seeds = len(sweep.seeds)
        methods = list(sweep.methods)
        policies = (len(methods) + len(sweep.baselines)) * seeds * len(sweep.algorithms)

        # dataset: generation rate on 20k transitions
        t = cpu_time(lambda: task.generate(20000, 0, s.dataset.action_noise), 1)
        stages["dataset"] = stages.get("dataset", 0) + t / 20000 * n

        # reward: the forward cost per member-state, measured on the paper's MLP
        zeros = torch.zeros(obs_dim)
        ens = make_reward_model("ensemble", obs_dim, tuple(s.reward.hidden_sizes), s.reward.ensemble_size, 0.5, 30,
                                0, zeros, zeros + 1)
        drop = make_reward_model("dropout", obs_dim, tuple(s.reward.hidden_sizes), 1, s.reward.dropout,
                                 s.reward.dropout_passes, 0, zeros, zeros + 1)
        states = torch.randn(8192, obs_dim)
        snips = torch.randn(100, s.queries.snippet_length, obs_dim)
        ens_state = cpu_time(lambda: ens.predict_rewards(states)) / len(states)  # all members
        drop_state = cpu_time(lambda: drop.mean_reward(states)) / len(states)
        drop_snip = cpu_time(lambda: drop.predict_returns(snips)) / len(snips)
        ens_step = cpu_time(lambda: ens.member_rewards(torch.randn(ens.train_members, 2, s.queries.snippet_length,
                                                                    obs_dim)).sum().backward())
        length, rounds = s.queries.snippet_length, s.reward.rounds
        evals = (rounds + 1) * (2 * s.queries.heldout_pairs * length + s.reward.correlation_sample)
        labels = s.reward.initial_pairs + rounds * s.reward.queries_per_round
        steps = s.reward.initial_epochs * s.reward.initial_pairs + sum(
            s.reward.initial_pairs + r * s.reward.queries_per_round for r in range(1, rounds + 1))
        steps = int(np.ceil(steps / s.reward.batch_size))
        reward, relabel = 0.0, 0.0
        for m in methods:
            dropout = m.startswith("dropout")
            per_state = drop_state if dropout else ens_state
            score = 0.0 if m == "random" else rounds * s.queries.pool_snippets * (
                drop_snip if dropout else ens_state * length)
            train = steps * ens_step * (1 / s.reward.ensemble_size if dropout else 1)
            reward += seeds * (score + evals * per_state + train)
            relabel += seeds * n * per_state
        stages["reward"] = stages.get("reward", 0) + reward
        stages["relabel"] = stages.get("relabel", 0) + relabel
        del labels

        # policy: updates at the task's sizes, plus the dataset-wide refresh (prepare) every period
        algo_name = sweep.algorithms[0]
        rate, _, _ = updates_per_second(algo_name, seconds=5, batch_size=s.rl.batch_size, obs_dim=obs_dim,
                                        act_dim=act_dim)
        algo = make_algorithm(algo_name, obs_dim, act_dim, dict(s.rl.params.get(algo_name, {})), seed=0)
        m = 100_000
        obs = torch.randn(m + 1, obs_dim)
        data = DatasetTensors(observations=obs[:-1], actions=torch.rand(m, act_dim) * 2 - 1, rewards=torch.randn(m),
                              next_observations=obs[1:], terminals=torch.zeros(m, dtype=torch.bool),
                              timeouts=torch.zeros(m, dtype=torch.bool),
                              episode_ends=torch.arange(m) == m - 1, next_is_following=torch.ones(m, dtype=torch.bool))
        train_rows = min(n, getattr(s.rl, "replay_buffer", None) or n)  # the authors' buffer, when set
        prepare = cpu_time(lambda: algo.prepare(data), 2) / m * train_rows
        config = getattr(algo, "config", None)
        if getattr(config, "alternating", False):  # rl.updates counts AWR iterations (protocol paper)
            gradient_updates, refreshes = s.rl.updates * config.updates_per_iteration, s.rl.updates + 1
        else:
            period = int(getattr(algo, "refresh_period", 0))
            gradient_updates, refreshes = s.rl.updates, 1 + (s.rl.updates - 1) // period if period else 1
        side_by_side = concurrent_rate(algo_name, obs_dim, act_dim, s.rl.batch_size, cpu_count()) / rate
        per_policy = (gradient_updates / rate + refreshes * prepare) / side_by_side
        params = dict(s.rl.params.get(algo_name, {}))
        if getattr(s.rl, "batched_policies", True) and algo_name in STACKABLE and algo_name == "awr":
            group, detail = stacked_group_seconds(algo_name, params, obs_dim, act_dim, policies, train_rows,
                                                  s.rl.updates, cpu_count())
            print(f"{task_name}: policies as one stacked group: {group / 3600:.2f} h wall ({detail})")
            stages["policy"] = stages.get("policy", 0) + group * cpu_count()
            policy_jobs.append((cpu_count(), group))  # one job on all cores: one round of `group`
        else:
            stages["policy"] = stages.get("policy", 0) + policies * per_policy
            policy_jobs.append((policies, per_policy))

        # evaluate: lockstep rollouts incl. building the envs
        episodes, max_steps = s.evaluation.episodes, s.evaluation.max_steps or task.episode_steps
        act = algo.act
        t0 = time.perf_counter()
        rollout_returns(task.make_env, act, 5, 0, max_steps)
        per_eval = (time.perf_counter() - t0) / 5 * episodes
        stages["evaluate"] = stages.get("evaluate", 0) + (policies + 1) * per_eval
        print(f"{task_name}: {n:,} transitions; {policies} policies x {gradient_updates:,} {algo_name} updates "
              f"({rate:.0f} updates/s alone, x{side_by_side:.2f} with {cpu_count()} side by side; "
              f"{refreshes} refreshes of {prepare:.1f} s = "
              f"{refreshes * prepare / (per_policy * side_by_side):.0%} of a policy's {per_policy / 3600:.2f} h); "
              f"ensemble {1 / ens_state:,.0f} states/s x {s.reward.ensemble_size} members, "
              f"dropout {1 / drop_snip:,.0f} snippets/s scored")
    total = sum(stages.values())
    cores = cpu_count()
    print("\n| stage | core-hours |\n|---|---|")
    for k, v in stages.items():
        print(f"| {k} | {v / 3600:.2f} |")
    # Policies are equal, long, 1-core jobs: P of them on C cores take ceil(P / C) rounds
    # (21 policies on 2 cores: 11 rounds, not 10.5); everything else packs around them.
    fixed = total - stages["policy"]
    rounds_wall = sum(math.ceil(count / cores) * each for count, each in policy_jobs)
    wall = max(total / cores, rounds_wall + fixed / cores)
    print(f"| total | {total / 3600:.2f} (about {wall / 3600:.1f} h on {cores} cores: "
          f"{sum(c for c, _ in policy_jobs)} policies in rounds of {cores}) |")
    fits = wall <= args.hours * 3600
    print(f"\nfits in {args.hours:g} h: {'yes' if fits else 'no'}")
    if not fits:
        scale = max(args.hours * 3600 - fixed / cores, 0) / rounds_wall
        print(f"the policy stage is {stages['policy'] / total:.0%} of the work; with everything else as is, "
              f"the RL budget that fits is {scale:.2f} x the workflow's "
              f"(rl.updates {int(s.rl.updates * scale):,} at the same refresh period)")
        for seeds in range(len(sweep.seeds) - 1, 0, -1):
            fewer = sum(math.ceil(count * seeds / len(sweep.seeds) / cores) * each for count, each in policy_jobs)
            hours = (fewer + fixed * seeds / len(sweep.seeds) / cores) / 3600
            print(f"with {seeds} seed(s) instead of {len(sweep.seeds)}: about {hours:.1f} h")


if __name__ == "__main__":
    main()
