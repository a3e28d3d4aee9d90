"""Stage `evaluate`: rollouts of a trained policy (or the random policy) in the task's env.

A task without an env (an inline task with ``env: none``) is not evaluated: the stage writes
an empty returns file and ``SKIPPED_FILE`` with the reason, and reports no return metric.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from opal_pipeline.data.tasks import get_task
from opal_pipeline.evaluation.rollouts import random_policy, rollout_returns
from opal_pipeline.stages.base import StageContext, StageDef, StageOutput
from opal_pipeline.stages.params import StageParams, keyed_when_set
from opal_pipeline.stages.policy import load_policy

RETURNS_FILE = "returns.parquet"
SKIPPED_FILE = "skipped.txt"


def _returns_table(returns: np.ndarray, lengths: np.ndarray) -> pa.Table:
    return pa.table({"episode": pa.array(np.arange(len(returns)), pa.int64()),
                     "return": pa.array(returns, pa.float64()), "length": pa.array(lengths, pa.int64())})


@dataclass(frozen=True)
class EvaluateParams(StageParams):
    """Rollouts of the input policy, or of the random policy (`policy: random`, no input) in
    `task` (a name or an inline entry); `supervisor` scores them instead of the task's reward."""

    task: Any
    episodes: int
    max_steps: int | None
    seed: int
    supervisor: str | None = None
    supervisor_sha256: str | None = keyed_when_set()
    policy: str | None = keyed_when_set()


def run(ctx: StageContext) -> StageOutput:
    p: EvaluateParams = ctx.params
    task = get_task(p.task)
    if not task.has_env:
        pq.write_table(_returns_table(np.zeros(0), np.zeros(0, np.int64)), ctx.out / RETURNS_FILE)
        (ctx.out / SKIPPED_FILE).write_text(f"not evaluated: task '{task.name}' has env: none\n")
        return StageOutput()
    max_steps = p.max_steps or task.episode_steps
    if "policy" in ctx.inputs:
        act = load_policy(ctx.inputs["policy"].path, ctx.device).act
    else:
        probe = task.make_env(None)
        act = random_policy(probe.action_space, p.seed)
        probe.close()
    make_env = task.make_env
    if p.supervisor:
        from opal_pipeline.data.supervisors import load_supervisor
        from opal_pipeline.evaluation.rollouts import ScoredEnv

        probe = task.make_env(None)
        supervisor = load_supervisor(p.supervisor, Path.cwd(), probe.observation_space.shape[0],
                                     probe.action_space.shape[0])
        probe.close()
        make_env = lambda seed: ScoredEnv(task.make_env(seed), supervisor.score)  # noqa: E731
    step = [0]

    def counted(observations: np.ndarray) -> np.ndarray:  # one batched call per step of the lockstep episodes
        step[0] += 1
        ctx.progress(step[0], max_steps, "steps")
        return act(observations)

    result = rollout_returns(make_env, counted, p.episodes, p.seed, max_steps)
    pq.write_table(_returns_table(result.returns, result.lengths), ctx.out / RETURNS_FILE)
    return StageOutput(metrics={"eval/return": float(result.returns.mean()),
                                "eval/return_std": float(result.returns.std()),
                                "eval/episode_length": float(result.lengths.mean())})


# 2: maze evaluation resets follow D4RL (cell +-0.1, velocity N(0, 0.1^2)); cached returns are stale.
STAGE = StageDef("evaluate", 2, run, EvaluateParams, memory_mb=768, gpu=True)
