"""Online SAC training with a replay buffer, periodic evaluation and resumable checkpoints.

The loop (rlkit / CleanRL style): ``learning_starts`` steps of uniform random actions, then one
SAC update per environment step on a minibatch of ``batch_size`` rows drawn uniformly from the
whole buffer. Episode e resets with seed ``derive_seed(seed, "episode", e)``; all other
randomness (random actions, exploration noise, minibatch indices) comes from one
``torch.Generator`` whose state is checkpointed, so a run resumed from a checkpoint produces
exactly the floats an uninterrupted run would (single-threaded torch, same CPU).

Checkpoints are written only at episode boundaries, at the first boundary after every
``eval_every`` steps, right after an evaluation of the deterministic policy (``eval_episodes``
episodes, seeds ``derive_seed(seed, "eval", k)``). A checkpoint folder holds:

* ``buffer-<start>.safetensors``: the replay rows [start, end) added since the previous
  checkpoint (written once, never rewritten);
* ``policy-<step>.safetensors``: the acting part of SAC at that evaluation (a few hundred kB);
* ``state-<step>.safetensors``: the full SAC state plus the loop's generator state (the
  previous one is deleted once the new progress.json is in place);
* ``progress.json``: written last (temp file, fsync, rename): the step, episode count, buffer
  chunk list and the evaluation history. A checkpoint exists iff its progress.json does.

The buffer keeps every transition (capacity = total steps, as D4RL's 1M-step SAC runs did), so
its first n rows are exactly what the agent had seen by step n: the medium-replay data.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from safetensors.numpy import load_file as load_numpy, save_file as save_numpy
from safetensors.torch import load_file, save_file

from opal_pipeline.rl.base import Batch
from opal_pipeline.rl.sac import SAC
from opal_pipeline.store.atomic import write_text_atomic
from opal_pipeline.store.keys import derive_seed

PROGRESS_FILE = "progress.json"
BUFFER_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts",
                 "episode_ids")


@dataclass(frozen=True)
class OnlineConfig:
    """Schedule of an online SAC run (defaults: the SAC paper / rlkit's MuJoCo settings)."""

    total_steps: int = 1_000_000
    """Environment steps of the whole run (D4RL trained its SAC policies for 1M steps)."""
    learning_starts: int = 5_000
    """Steps of uniform random actions before the first update (CleanRL's 5e3)."""
    batch_size: int = 256
    """Minibatch rows per update."""
    eval_every: int = 5_000
    """Evaluate and checkpoint at the first episode end after every this many steps."""
    eval_episodes: int = 5
    """Deterministic-policy episodes per evaluation."""
    max_episode_steps: int = 1_000
    """Episodes are cut (a timeout, not a terminal) after this many steps."""

    def __post_init__(self) -> None:
        for name in ("total_steps", "batch_size", "eval_every", "eval_episodes", "max_episode_steps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"OnlineConfig: '{name}' must be > 0 (got {getattr(self, name)})")
        if self.learning_starts < 0:
            raise ValueError(f"OnlineConfig: 'learning_starts' must be >= 0 (got {self.learning_starts})")


@dataclass
class Evaluation:
    """One evaluation: env step, wall seconds since the run began, returns of each episode."""

    step: int
    wall_s: float
    returns: list[float]
    policy_file: str

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))


@dataclass
class Progress:
    """What progress.json holds (see the module docstring)."""

    step: int = 0
    episodes: int = 0
    wall_s: float = 0.0
    state_file: str = ""
    chunks: list[list[int]] = field(default_factory=list)
    evaluations: list[Evaluation] = field(default_factory=list)

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "evaluations": [asdict(e) for e in self.evaluations]},
                          indent=1, sort_keys=True)

    @classmethod
    def read(cls, folder: Path) -> Progress | None:
        path = folder / PROGRESS_FILE
        if not path.is_file():
            return None
        raw = json.loads(path.read_text())
        return cls(step=raw["step"], episodes=raw["episodes"], wall_s=raw["wall_s"],
                   state_file=raw["state_file"], chunks=raw["chunks"],
                   evaluations=[Evaluation(**e) for e in raw["evaluations"]])


class ReplayBuffer:
    """Transitions in preallocated numpy arrays of `capacity` rows; ``size`` rows are filled."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.size = 0
        self.data = {
            "observations": np.zeros((capacity, obs_dim), np.float32),
            "actions": np.zeros((capacity, act_dim), np.float32),
            "rewards": np.zeros(capacity, np.float32),
            "next_observations": np.zeros((capacity, obs_dim), np.float32),
            "terminals": np.zeros(capacity, np.bool_),
            "timeouts": np.zeros(capacity, np.bool_),
            "episode_ids": np.zeros(capacity, np.int64),
        }

    def add(self, **row: Any) -> None:
        """Append one transition (a value for each of BUFFER_FIELDS)."""
        for name, array in self.data.items():
            array[self.size] = row[name]
        self.size += 1

    def rows(self, start: int, end: int) -> dict[str, np.ndarray]:
        """Copies of rows [start, end) of every field."""
        return {name: np.ascontiguousarray(array[start:end]) for name, array in self.data.items()}

    def load_rows(self, start: int, rows: dict[str, np.ndarray]) -> None:
        n = len(rows["rewards"])
        for name, array in self.data.items():
            array[start:start + n] = rows[name]
        self.size = max(self.size, start + n)

    def sample(self, generator: torch.Generator, batch_size: int) -> Batch:
        """A uniform minibatch of the filled rows (indices drawn from `generator`)."""
        idx = torch.randint(self.size, (batch_size,), generator=generator).numpy()
        d = self.data

        def t(name: str) -> torch.Tensor:
            return torch.from_numpy(d[name][idx].astype(np.float32, copy=False))

        return Batch(observations=t("observations"), actions=t("actions"), rewards=t("rewards"),
                     next_observations=t("next_observations"), terminals=t("terminals"))


def evaluate(agent: SAC, make_env: Callable[[], gymnasium.Env], episodes: int, seed: int,
             max_steps: int) -> list[float]:
    """Returns of `episodes` deterministic-policy episodes (episode k resets with a derived seed)."""
    env = make_env()
    try:
        returns = []
        for k in range(episodes):
            obs, _ = env.reset(seed=derive_seed(seed, "eval", k))
            total = 0.0
            for _ in range(max_steps):
                obs, reward, terminated, truncated, _ = env.step(agent.act(obs[None])[0])
                total += float(reward)
                if terminated or truncated:
                    break
            returns.append(total)
        return returns
    finally:
        env.close()


class OnlineRun:
    """One resumable SAC run writing checkpoints into `folder` (see the module docstring)."""

    def __init__(self, make_env: Callable[[], gymnasium.Env], agent: SAC, config: OnlineConfig,
                 seed: int, folder: Path, log: Callable[[str], None] = lambda message: None) -> None:
        self.make_env, self.agent, self.config, self.seed = make_env, agent, config, seed
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.generator = torch.Generator().manual_seed(derive_seed(seed, "online-loop"))
        self.buffer = ReplayBuffer(config.total_steps, agent.obs_dim, agent.act_dim)
        self.progress = Progress()
        self._resume()

    def _resume(self) -> None:
        progress = Progress.read(self.folder)
        if progress is None:
            return
        state = load_file(self.folder / progress.state_file)
        self.generator.set_state(state.pop("loop_rng_state"))
        self.agent.load_state_dict(state)
        for start, _end in progress.chunks:
            self.buffer.load_rows(start, load_numpy(self.folder / f"buffer-{start:08d}.safetensors"))
        if self.buffer.size != progress.step:
            raise ValueError(f"{self.folder}: buffer chunks hold {self.buffer.size} rows; progress.json says "
                             f"step {progress.step}")
        self.progress = progress
        self.log(f"resumed at step {progress.step} ({len(progress.evaluations)} evaluations)")

    @property
    def done(self) -> bool:
        return self.progress.step >= self.config.total_steps

    def run(self, stop_after_s: float | None = None) -> Progress:
        """Train until total_steps (or, at a checkpoint, once `stop_after_s` wall seconds passed)."""
        started = time.perf_counter() - self.progress.wall_s
        env = self.make_env()
        try:
            next_eval = (self.progress.step // self.config.eval_every + 1) * self.config.eval_every
            while not self.done:
                self._episode(env)
                if self.progress.step >= next_eval or self.done:
                    self._checkpoint(time.perf_counter() - started)
                    next_eval = (self.progress.step // self.config.eval_every + 1) * self.config.eval_every
                    if stop_after_s is not None and time.perf_counter() - started >= stop_after_s:
                        break
        finally:
            env.close()
        return self.progress

    def _action(self, obs: np.ndarray) -> np.ndarray:
        if self.progress.step < self.config.learning_starts:
            return (torch.rand(self.agent.act_dim, generator=self.generator) * 2.0 - 1.0).numpy()
        return self.agent.explore(obs[None], self.generator)[0]

    def _episode(self, env: gymnasium.Env) -> None:
        """One episode (or its part up to total_steps), one update per step after learning_starts."""
        c, p = self.config, self.progress
        obs, _ = env.reset(seed=derive_seed(self.seed, "episode", p.episodes))
        for t in range(1, c.max_episode_steps + 1):
            action = self._action(obs)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            timeout = (t == c.max_episode_steps or truncated or p.step + 1 >= c.total_steps) and not terminated
            self.buffer.add(observations=obs, actions=action, rewards=reward, next_observations=next_obs,
                            terminals=terminated, timeouts=timeout, episode_ids=p.episodes)
            p.step += 1
            if p.step >= c.learning_starts:
                self.agent.update(self.buffer.sample(self.generator, c.batch_size))
            obs = next_obs
            if terminated or timeout:
                break
        p.episodes += 1

    def _checkpoint(self, wall_s: float) -> None:
        p, c = self.progress, self.config
        returns = evaluate(self.agent, self.make_env, c.eval_episodes, self.seed, c.max_episode_steps)
        policy_file = f"policy-{p.step:08d}.safetensors"
        save_file(self.agent.policy_state(), self.folder / policy_file)
        start = p.chunks[-1][1] if p.chunks else 0
        save_numpy(self.buffer.rows(start, p.step), self.folder / f"buffer-{start:08d}.safetensors")
        state = {**self.agent.state_dict(), "loop_rng_state": self.generator.get_state()}
        old_state = p.state_file
        p.state_file = f"state-{p.step:08d}.safetensors"
        save_file(state, self.folder / p.state_file)
        _fsync(self.folder / p.state_file)
        p.chunks.append([start, p.step])
        p.wall_s = wall_s
        p.evaluations.append(Evaluation(p.step, wall_s, returns, policy_file))
        write_text_atomic(self.folder / PROGRESS_FILE, p.to_json())
        if old_state and old_state != p.state_file:
            (self.folder / old_state).unlink(missing_ok=True)
        self.log(f"step {p.step}: eval return {np.mean(returns):.1f} +- {np.std(returns):.1f} "
                 f"({wall_s:.0f} s)")

    def buffer_rows(self, end: int) -> dict[str, np.ndarray]:
        """The first `end` replay rows (the medium-replay data when end is the medium step)."""
        return self.buffer.rows(0, end)


def _fsync(path: Path) -> None:
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def read_buffer(folder: Path, end: int) -> dict[str, np.ndarray]:
    """The first `end` replay rows of a checkpoint folder, from its buffer chunks (ValueError if
    the checkpoints hold fewer)."""
    progress = Progress.read(Path(folder))
    if progress is None or progress.step < end:
        raise ValueError(f"{folder}: the checkpoints hold {0 if progress is None else progress.step} "
                         f"replay rows; {end} were asked for")
    parts = [load_numpy(Path(folder) / f"buffer-{start:08d}.safetensors")
             for start, _ in progress.chunks if start < end]
    return {name: np.concatenate([p[name] for p in parts])[:end] for name in BUFFER_FIELDS}
