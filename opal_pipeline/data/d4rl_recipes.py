"""D4RL-style behaviour datasets (medium, medium-replay, medium-expert, expert), regenerated.

D4RL's recipe (Fu et al. 2020; ``scripts/generation/mujoco/*.py`` of Farama-Foundation/D4RL):
train SAC online for 1M steps (rlkit); "medium" is an early policy at about a third of the
expert's return, "expert" the end of training. Then, as its scripts do:

* ``collect_data.py``: roll the policy out with *sampled* actions (``distr.sample()`` of the
  tanh-Gaussian, no extra noise) for ``num_data`` = 1M transitions in whole episodes of at most
  1000 steps (``timeouts`` at step 1000, ``terminals`` when the env ends earlier), the last
  episode cut at 1M;
* the medium level: the first checkpoint whose sampled-action return lies in 25-45% of the
  expert's (``select_levels``; D4RL: "about a third"); the expert: the best of the run's last
  checkpoints by the same measure (D4RL: the end of training);
* ``convert_buffer.py``: "medium-replay" is the replay buffer as it is, every transition the
  agent saw up to the medium checkpoint (random warm-up steps included);
* ``stitch_dataset.py``: "medium-expert" = the medium data up to its last complete episode,
  then the expert data, at most 2M rows.

Everything here is plain numpy / torch: ``BehaviourPolicy`` is the shipped acting part of a SAC
checkpoint, ``rollout`` collects data with it, ``stitch`` concatenates datasets. Which
checkpoints are "medium" and "expert" is decided by ``select_levels`` from the evaluation
history of the run (rl/online.py).
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import torch
from safetensors.torch import load_file

from opal_pipeline.data.schema import TransitionDataset
from opal_pipeline.rl.modules import TanhGaussianActor
from opal_pipeline.rl.modules import ObsNormalizer
from opal_pipeline.rl.sac import POLICY_PREFIXES, sample_actor

MEDIUM_FRACTION = 1.0 / 3.0
"""D4RL's medium level: a checkpoint at about this fraction of the expert's return."""
MEDIUM_BAND = (0.25, 0.45)
"""The accepted medium returns, as fractions of the expert's (issue 22's target); the first
checkpoint inside it is "medium" (``select_levels``)."""
DATASET_STEPS = 1_000_000
"""D4RL's size of the medium and expert datasets (``collect_data.py --num_data``)."""
MEDIUM_EXPERT_MAX = 2_000_000
"""``stitch_dataset.py --maxlen``."""
MAX_PATH = 1000
"""``collect_data.py --max_path``."""


@dataclass(frozen=True)
class BehaviourEnv:
    """One env whose SAC run yields the datasets: `task` as in dataset names ('hopper'),
    `env_id` the gymnasium id, obs/act dims, and `published_expert`, a published SAC return on
    this env (at 1M steps where the source says so; `published_source` says where it comes
    from), used as "the expert's" return until our own run reaches its end."""

    task: str
    env_id: str
    obs_dim: int
    act_dim: int
    published_expert: float
    published_source: str

    def make_env(self, seed: int | None = None) -> gymnasium.Env:
        from opal_pipeline.data.mujoco_random import make_locomotion_env

        return make_locomotion_env(self.env_id, seed)


PUBLISHED_1M_BAND = {"hopper": (1481.20, 3593.70)}
"""Published SAC returns within the first 1M steps on Hopper, the band an expert run here should
reach. Low: CleanRL's sac_continuous_action on Hopper-v4 at exactly 1M steps, its weakest of
seeds 1-5 (Hugging Face sdpkjc/Hopper-v4-sac_continuous_action-seed1..5: 2712.63, 1481.20,
2600.97, 2819.87, 1680.67). High: Tianshou's MuJoCo benchmark (thu-ml/tianshou
examples/mujoco/README.md), SAC on Hopper-v3 3542.2 +- 51.5, the best average over 10 seeds in
the first 1M steps plus one standard deviation; the same table reads SpinningUp ~3150 and the
SAC paper ~3370. v3, v4 and v5 share Hopper's model and reward."""
MINARI_SOURCE = ("farama-minari/{env}-SAC-expert on Hugging Face (the SB3 SAC policy behind Minari's "
                 "mujoco/{task}/expert-v0 datasets), self-reported mean_reward")
BEHAVIOUR_ENVS: dict[str, BehaviourEnv] = {
    "hopper": BehaviourEnv("hopper", "Hopper-v5", 11, 3, 2259.07,
                           "CleanRL sac_continuous_action at 1M steps, mean of seeds 1-5 on Hopper-v4 (Hugging "
                           "Face sdpkjc/Hopper-v4-sac_continuous_action-seed1..5: 2712.63, 1481.20, 2600.97, "
                           "2819.87, 1680.67; v5 keeps v4's model and reward). Higher, steps unknown: "
                           + MINARI_SOURCE.format(env="Hopper-v5", task="hopper") + " 4098.17 +- 247.70"),
    "halfcheetah": BehaviourEnv("halfcheetah", "HalfCheetah-v5", 17, 6, 11448.22,
                                MINARI_SOURCE.format(env="HalfCheetah-v5", task="halfcheetah")
                                + " 11448.22 +- 96.24"),
    "walker2d": BehaviourEnv("walker2d", "Walker2d-v5", 17, 6, 6956.61,
                             MINARI_SOURCE.format(env="Walker2d-v5", task="walker2d") + " 6956.61 +- 15.95"),
}


def get_behaviour_env(task: str) -> BehaviourEnv:
    try:
        return BEHAVIOUR_ENVS[task]
    except KeyError:
        raise ValueError(f"unknown behaviour env '{task}'; expected one of {sorted(BEHAVIOUR_ENVS)}") from None


# --------------------------------------------------------------------------- levels

EXPERT_WINDOW = 10
"""A finished run's expert is the best of its last this many checkpoints (D4RL: "the end of
training"); Hopper's evaluations swing between checkpoints of a converged run (650-1,000 one
checkpoint, 3,400-3,500 the next), so the very last one would make the expert a coin toss."""
SELECTION_EPISODES = 50
"""Sampled-action episodes each candidate checkpoint is measured with (start states seeded
0, 1, ...; the policy's noise seeded 0), as its data would be rolled out."""


@dataclass(frozen=True)
class Level:
    """A chosen checkpoint: its step, its sampled-action mean return (what its data look like),
    its policy file and the run's own deterministic evaluation of it."""

    step: int
    mean_return: float
    policy_file: str
    deterministic_return: float


@dataclass(frozen=True)
class LevelChoice:
    """The levels of a run; `expert_return` cuts the medium band (`expert_source` says whose
    it is); `measured` maps each step measured on the way to its sampled returns (shape (E,))."""

    levels: dict[str, Level]
    expert_return: float
    expert_source: str
    measured: dict[int, np.ndarray]


def select_levels(evaluations: Sequence[tuple[int, float, str]], measure: Callable[[str], np.ndarray],
                  published_expert: float, finished: bool, published_source: str = "published",
                  expert_window: int = EXPERT_WINDOW,
                  wanted: Collection[str] = ("medium", "expert")) -> LevelChoice:
    """The D4RL levels of a run from its (step, deterministic mean return, policy file)
    evaluations, in order; `measure(policy_file)` rolls a checkpoint out with sampled actions
    and returns its episode returns (shape (E,)), the measure both choices use.

    "expert" (only when the run `finished`): the checkpoint of the last `expert_window` with
    the highest sampled mean; that mean is the expert return. An unfinished run has no expert
    and cuts its band from `published_expert`. "medium": the first checkpoint whose sampled
    mean lies in MEDIUM_BAND (25-45%) of the expert return, D4RL's "about a third"; Hopper's
    returns jump (400 -> 1,127 -> 683 here), so the literal "first to reach 1/3" can land far
    above a third; when no checkpoint lies in the band, that literal rule is the fallback.
    Checkpoints are measured lazily in order, each once; a level not reached is absent, and so
    is one not `wanted` (an expert added to a folder whose medium came from another run chooses
    only the expert, and measures only the expert's candidates).
    """
    unknown = set(wanted) - {"medium", "expert"}
    if unknown:
        raise ValueError(f"unknown behaviour level(s) {sorted(unknown)}; expected 'medium' or 'expert'")
    measured: dict[int, np.ndarray] = {}

    def sampled_mean(evaluation) -> float:
        step, _, policy_file = evaluation
        if step not in measured:
            measured[step] = np.asarray(measure(policy_file), dtype=np.float64)
        return float(measured[step].mean())

    def level(evaluation) -> Level:
        step, deterministic, policy_file = evaluation
        return Level(int(step), sampled_mean(evaluation), policy_file, float(deterministic))

    levels: dict[str, Level] = {}
    expert_return, source = published_expert, published_source
    if finished and evaluations and "expert" in wanted:
        best = max(evaluations[-expert_window:], key=sampled_mean)  # ties: the earliest
        levels["expert"] = level(best)
        expert_return = levels["expert"].mean_return
        source = (f"this run's expert: the best of its last {expert_window} checkpoints by the mean of "
                  f"{len(measured[best[0]])} sampled-action episodes")
    if "medium" not in wanted:
        return LevelChoice(levels, float(expert_return), source, measured)
    low, high = (fraction * expert_return for fraction in MEDIUM_BAND)
    first_reaching = None
    for evaluation in evaluations:
        value = sampled_mean(evaluation)
        if low <= value <= high:
            levels["medium"] = level(evaluation)
            break
        if first_reaching is None and value >= MEDIUM_FRACTION * expert_return:
            first_reaching = evaluation
    else:
        if first_reaching is not None:
            levels["medium"] = level(first_reaching)
    return LevelChoice(levels, float(expert_return), source, measured)


# --------------------------------------------------------------------------- policies

class BehaviourPolicy:
    """The acting part of a SAC checkpoint (tanh-Gaussian actor + observation statistics).

    ``sample(obs (B, D)) -> (B, A)`` draws a ~ pi(.|s) from the policy's own generator (what
    D4RL's collect_data.py does); ``act`` gives the deterministic tanh(mu(s)).
    """

    def __init__(self, state: dict[str, torch.Tensor], obs_dim: int, act_dim: int, seed: int = 0) -> None:
        self.obs_dim = obs_dim
        hidden = actor_hidden_sizes(state)
        self.actor = TanhGaussianActor(obs_dim, act_dim, hidden, torch.Generator().manual_seed(0))
        self.obs_norm = ObsNormalizer(obs_dim)
        expected = {f"actor.{k}" for k in self.actor.state_dict()} | {f"obs_norm.{k}" for k in
                                                                       self.obs_norm.state_dict()}
        if set(state) != expected:
            raise ValueError(f"behaviour policy: keys {sorted(state)[:6]}...; expected {sorted(expected)}")
        self.actor.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("actor.")})
        self.obs_norm.load_state_dict({k[9:]: v for k, v in state.items() if k.startswith("obs_norm.")})
        self.generator = torch.Generator().manual_seed(seed)

    @classmethod
    def load(cls, path: Path, obs_dim: int, act_dim: int, seed: int = 0) -> BehaviourPolicy:
        state = load_file(path)
        return cls({k: v for k, v in state.items() if k.startswith(POLICY_PREFIXES)}, obs_dim, act_dim, seed)

    def sample(self, observations: np.ndarray) -> np.ndarray:
        """(B, D) -> (B, A) float32 actions a ~ pi(.|s)."""
        return sample_actor(self.actor, self.obs_norm, observations, self.obs_dim, self.generator)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """(B, D) -> (B, A) float32 deterministic actions tanh(mu(s))."""
        with torch.inference_mode():
            obs = torch.from_numpy(np.asarray(observations, dtype=np.float32))
            return self.actor.deterministic(self.obs_norm(obs)).numpy()


def actor_hidden_sizes(state: dict[str, torch.Tensor]) -> tuple[int, ...]:
    """Hidden widths of a TanhGaussianActor from its weights (``actor.net.<i>.weight``)."""
    weights = sorted((int(k.split(".")[2]), v) for k, v in state.items()
                     if k.startswith("actor.net.") and k.endswith(".weight"))
    return tuple(int(w.shape[0]) for _, w in weights[:-1])


# --------------------------------------------------------------------------- data

def rollout(policy: Callable[[np.ndarray], np.ndarray], env: gymnasium.Env, steps: int, seed: int,
            max_path: int = MAX_PATH) -> TransitionDataset:
    """`steps` transitions of whole episodes under `policy` (obs (1, D) -> actions (1, A)).

    As D4RL's collect_data.py: only finished episodes are kept, the run stops once `steps`
    rows are collected and the last episode is cut there (its last row then marked a timeout
    here, so episode boundaries stay explicit). Episode e resets with seed (seed, e).
    ``gt_rewards`` is the env's reward.
    """
    from opal_pipeline.store.keys import derive_seed

    parts: dict[str, list] = {k: [] for k in ("obs", "act", "next", "rew", "term", "tout", "ids")}
    total, episode = 0, 0
    while total < steps:
        obs, _ = env.reset(seed=derive_seed(seed, "rollout", episode))
        rows: dict[str, list] = {k: [] for k in parts}
        for t in range(1, max_path + 1):
            action = np.asarray(policy(obs[None])[0], dtype=np.float32)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            timeout = t == max_path or (truncated and not terminated)
            for key, value in zip(("obs", "act", "next", "rew", "term", "tout", "ids"),
                                  (obs, action, next_obs, reward, terminated and not timeout, timeout, episode)):
                rows[key].append(value)
            obs = next_obs
            if terminated or timeout:
                break
        for key in parts:
            parts[key].extend(rows[key])
        total += len(rows["rew"])
        episode += 1
    return _dataset(parts, steps)


def _dataset(parts: dict[str, list], steps: int) -> TransitionDataset:
    terminals = np.asarray(parts["term"][:steps], dtype=bool)
    timeouts = np.asarray(parts["tout"][:steps], dtype=bool)
    if not (terminals[-1] or timeouts[-1]):
        timeouts[-1] = True  # the cut episode
    ids = np.asarray(parts["ids"][:steps], dtype=np.int64)
    return TransitionDataset(
        observations=np.asarray(parts["obs"][:steps], dtype=np.float32),
        actions=np.asarray(parts["act"][:steps], dtype=np.float32),
        next_observations=np.asarray(parts["next"][:steps], dtype=np.float32),
        terminals=terminals, timeouts=timeouts, episode_ids=ids, segment_ids=ids.copy(),
        gt_rewards=np.asarray(parts["rew"][:steps], dtype=np.float32),
    )


def replay_dataset(rows: dict[str, np.ndarray]) -> TransitionDataset:
    """The replay buffer rows (rl/online.ReplayBuffer.rows) as a dataset, as they are.

    The buffer's last episode may be running at the medium checkpoint's step; checkpoints fall
    on episode ends (rl/online.py), so it is not. ``gt_rewards`` = the env rewards stored.
    """
    ids = rows["episode_ids"].astype(np.int64)
    return TransitionDataset(
        observations=rows["observations"], actions=rows["actions"],
        next_observations=rows["next_observations"], terminals=rows["terminals"].astype(bool),
        timeouts=rows["timeouts"].astype(bool), episode_ids=ids, segment_ids=ids.copy(),
        gt_rewards=rows["rewards"].astype(np.float32),
    )


def stitch(first: TransitionDataset, second: TransitionDataset,
           max_rows: int = MEDIUM_EXPERT_MAX) -> TransitionDataset:
    """stitch_dataset.py: `first` up to its last episode end, then `second`, at most `max_rows`.

    Episode ids of `second` are shifted past `first`'s so they stay unique.
    """
    ends = np.flatnonzero(first.terminals | first.timeouts)
    n = int(ends[-1]) + 1 if len(ends) else 0
    offset = int(first.episode_ids[:n].max()) + 1 if n else 0

    def cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([a[:n], b])[:max_rows]

    ids = cat(first.episode_ids, second.episode_ids + offset)
    out = TransitionDataset(
        observations=cat(first.observations, second.observations),
        actions=cat(first.actions, second.actions),
        next_observations=cat(first.next_observations, second.next_observations),
        terminals=cat(first.terminals, second.terminals), timeouts=cat(first.timeouts, second.timeouts),
        episode_ids=ids, segment_ids=ids.copy(), gt_rewards=cat(first.gt_rewards, second.gt_rewards),
    )
    if not (out.terminals[-1] or out.timeouts[-1]):
        out.timeouts[-1] = True
    return out


def episode_returns(data: TransitionDataset) -> np.ndarray:
    """(E,) sum of gt_rewards per episode id, in order of first appearance."""
    ids, first = np.unique(data.episode_ids, return_index=True)
    order = np.argsort(first)
    sums = np.bincount(np.searchsorted(ids, data.episode_ids), weights=data.gt_rewards)
    return sums[order]
