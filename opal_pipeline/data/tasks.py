"""The task registry: each task names its data recipe, its evaluation env and its defaults.

A task's `defaults` are section overrides layered under the workflow (for example the
paper's query schedule for that domain).  Tasks with the same `data_recipe` generate the same
transitions from the same (steps, seed, action_noise) and differ only in their ground-truth
score (`gt_score`, written to ``gt_rewards``), so a store keyed by the recipe can share one
generated dataset and relabel it with ``task.relabel(data)``.

Reference scores (``reference_scores``) were measured here with
``measure_reference_scores(task, episodes=20, seed=0)`` (opal_pipeline.data.reference): the
mean evaluation return of a uniform random policy ("random") and, where one exists, of a
hand-written controller ("controller": the waypoint controller for the mazes).  D4RL's
published reference scores do not apply: the data and envs here are regenerated (gymnasium v5
MuJoCo, gymnasium-robotics PointMaze), not D4RL's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

import gymnasium
import numpy as np

from opal_pipeline.data.schema import DatasetError, TransitionDataset

Score = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
"""gt_score(observations (N, D), actions (N, A), next_observations (N, D)) -> (N,) float32."""

MAZE_RECIPE = "d4rl-goals"
"""Names the maze data recipe in the transitions key: D4RL's generator, ported rule for rule
(data/maze2d.py; it was "random-goals" with a reactive controller before)."""
MAZE_REWARD_DEFAULTS = {"reward": {"initial_pairs": 5, "initial_epochs": 5, "queries_per_round": 1,
                                   "epochs_per_round": 1}}
"""The paper's maze schedule: 5 initial pairs, 5 epochs, 1 query and 1 epoch per round."""
MUJOCO_REWARD_DEFAULTS = {"reward": {"initial_pairs": 50, "queries_per_round": 10, "initial_epochs": 5,
                                     "epochs_per_round": 1}}
"""The paper's MuJoCo schedule (section 5.2.2): 50 initial pairs, 10 queries per round."""
CARTPOLE_DEFAULTS = {"dataset": {"steps": 200_000},
                     "reward": {"initial_pairs": 10, "queries_per_round": 2, "initial_epochs": 5,
                                "epochs_per_round": 1}}
"""CartPole (5.3.3; the paper gives no schedule): its 1,000 x 200-step dataset, and a schedule
between the mazes' and MuJoCo's (5-D observations, 1-D action): 10 initial pairs, 2 per round."""
OPEN_MAZE_DEFAULTS = {"reward": {"initial_pairs": 10, "queries_per_round": 2, "initial_epochs": 5,
                                 "epochs_per_round": 1}}
"""Open-maze behaviours (5.3.2; no schedule given): a shaped behaviour needs more comparisons
than a goal, so 10 initial pairs and 2 queries per round (the paper used 25 queries in 5.3.1)."""
NEEDS_DATA = "needs data: supply a Minari/D4RL file via dataset.path"


@dataclass(frozen=True)
class TaskView:
    """How the labeling page and the report show a task, declared by the task (no caller
    branches on family names): `kind` maze (a map: `maze` names the layout, `goal` whether
    it has a goal to draw, `blocked` (row, col) cells it forbids), clip (MuJoCo frames of
    `env_id`), cartpole (drawn), or series (plots of the observations)."""

    kind: str = "series"
    maze: str = ""
    goal: bool = False
    blocked: tuple[tuple[int, int], ...] = ()
    env_id: str = ""

    @property
    def has_clips(self) -> bool:
        """Whether a report can render this task's rollouts (MuJoCo frames or the CartPole drawing)."""
        return self.kind in ("clip", "cartpole")


@dataclass(frozen=True)
class TaskSpec:
    """name: as used in workflows; generate(steps, seed, action_noise) -> dataset whose
    gt_rewards are this task's score; make_env(seed) -> a gymnasium env with flat float32
    observations whose reward is the task's ground truth; episode_steps: evaluation episode
    length.  data_recipe: tasks sharing it share transitions (see the module docstring);
    gt_score: the per-transition ground truth (None where it comes with the data);
    reference_scores: measured mean returns, e.g. {"random": ..., "controller": ...};
    make_controller: () -> controller(obs (D,)) -> action (A,), a hand-written reference
    policy (one per episode), or None; needs_data: the data cannot be generated here.
    make_env is None for an inline task with ``env: none`` (nothing evaluates its policies;
    see ``has_env``); view: how the page and the report show it (TaskView)."""

    name: str
    family: str
    description: str
    source: str
    generate: Callable[[int, int, float], TransitionDataset]
    make_env: Callable[[int | None], gymnasium.Env] | None
    episode_steps: int
    defaults: dict[str, Any] = field(default_factory=dict)
    data_recipe: str = ""
    gt_score: Score | None = None
    reference_scores: dict[str, float] = field(default_factory=dict)
    make_controller: Callable[[], Callable[[np.ndarray], np.ndarray]] | None = None
    needs_data: bool = False
    view: TaskView = TaskView()

    @property
    def has_env(self) -> bool:
        """Whether an env evaluates this task's policies (False for ``env: none``)."""
        return self.make_env is not None

    @property
    def default_steps(self) -> int:
        """The dataset size used when the workflow does not set dataset.steps."""
        return int(self.defaults.get("dataset", {}).get("steps", 1_000_000))

    def relabel(self, data: TransitionDataset) -> TransitionDataset:
        """`data` with gt_rewards = this task's gt_score (data unchanged when there is none)."""
        if self.gt_score is None:
            return data
        gt = np.asarray(self.gt_score(data.observations, data.actions, data.next_observations),
                        dtype=np.float32)
        return replace(data, gt_rewards=gt)


# --------------------------------------------------------------------------- mazes

def _maze_task(name: str, maze: str, description: str, reference: dict[str, float],
               steps: int = 1_000_000) -> TaskSpec:
    """A D4RL maze2d-dense task; `steps`: D4RL's dataset size (umaze 1M, medium 2M)."""
    from opal_pipeline.data import maze2d

    spec = maze2d.get_maze(maze)

    def controller() -> Callable[[np.ndarray], np.ndarray]:
        from opal_pipeline.data.behaviours import goal_controller

        return goal_controller(maze, spec.goal_xy)

    return TaskSpec(
        name=name,
        family="maze2d",
        description=description,
        source="generated: PointMaze waypoint controller to random goals (D4RL recipe)",
        generate=lambda steps, seed, noise: maze2d.generate_maze2d(maze, steps, seed, action_noise=noise),
        make_env=lambda seed: maze2d.make_maze2d_eval_env(maze, seed),
        episode_steps=spec.episode_length,
        defaults={**MAZE_REWARD_DEFAULTS, "dataset": {"steps": steps}},
        data_recipe=f"pointmaze-{maze}-{MAZE_RECIPE}",
        gt_score=lambda obs, act, nxt: spec.gt_reward(nxt),
        reference_scores=reference,
        make_controller=controller,
        view=TaskView("maze", maze=maze, goal=True),
    )


def _scored_maze_task(name: str, maze: str, family: str, description: str, score: Score,
                      controller: Callable[[], Callable[[np.ndarray], np.ndarray]],
                      episode_steps: int, defaults: dict[str, Any],
                      reference: dict[str, float], view: TaskView) -> TaskSpec:
    """A PointMaze task on `maze`'s random-goal data whose ground truth is `score`."""
    from opal_pipeline.data import maze2d

    def generate(steps: int, seed: int, noise: float) -> TransitionDataset:
        data = maze2d.generate_maze2d(maze, steps, seed, action_noise=noise)
        return replace(data, gt_rewards=np.asarray(score(data.observations, data.actions,
                                                         data.next_observations), dtype=np.float32))

    def make_env(seed: int | None) -> gymnasium.Env:
        from opal_pipeline.data.behaviours import make_scored_maze_env

        return make_scored_maze_env(maze, score, seed, episode_length=episode_steps)

    return TaskSpec(
        name=name, family=family, description=description,
        source="generated: PointMaze waypoint controller to random goals (D4RL recipe)",
        generate=generate, make_env=make_env, episode_steps=episode_steps, defaults=defaults,
        data_recipe=f"pointmaze-{maze}-{MAZE_RECIPE}", gt_score=score,
        reference_scores=reference, make_controller=controller, view=view,
    )


def _constrained_task() -> TaskSpec:
    from opal_pipeline.data import behaviours, maze2d

    def controller() -> Callable[[np.ndarray], np.ndarray]:
        return behaviours.goal_controller("medium", maze2d.MAZES["medium"].goal_xy,
                                          blocked=behaviours.CONSTRAINT_CELLS)

    return _scored_maze_task(
        "maze2d-medium-constrained", "medium", "maze2d",
        "PointMaze medium: reach the goal, never enter the constraint cell (3, 3) (penalty 1/step)",
        behaviours.constrained_medium_score, controller, maze2d.MAZES["medium"].episode_length,
        MAZE_REWARD_DEFAULTS, {"random": 39.473, "controller": 487.27},
        TaskView("maze", maze="medium", goal=True, blocked=tuple(tuple(c) for c in behaviours.CONSTRAINT_CELLS)),
    )


def _open_maze_task(behaviour: str, description: str, reference: dict[str, float]) -> TaskSpec:
    from opal_pipeline.data import behaviours

    return _scored_maze_task(
        f"open-maze-{behaviour}", "open", "open-maze", description,
        behaviours.OPEN_MAZE_SCORES[behaviour], lambda: behaviours.behaviour_controller(behaviour),
        OPEN_MAZE_EPISODE_STEPS, OPEN_MAZE_DEFAULTS, reference, TaskView("maze", maze="open"),
    )


OPEN_MAZE_EPISODE_STEPS = 300
"""Open-maze behaviour episodes: 3 s (one 1 m orbit takes ~2.5 s at the data's mean speed)."""


# --------------------------------------------------------------------------- MuJoCo, CartPole

def _locomotion_task(name: str, task: str, description: str, reference: dict[str, float]) -> TaskSpec:
    from opal_pipeline.data import mujoco_random

    env_id = mujoco_random.LOCOMOTION[task].env_id
    return TaskSpec(
        name=name, family="mujoco", description=description,
        source=f"generated: gymnasium {env_id} under a uniform random policy (D4RL random recipe)",
        generate=lambda steps, seed, noise: mujoco_random.generate_locomotion_random(task, steps, seed),
        make_env=lambda seed: mujoco_random.make_locomotion_env(env_id, seed),
        episode_steps=mujoco_random.MAX_EPISODE_STEPS,
        defaults=MUJOCO_REWARD_DEFAULTS,
        data_recipe=f"{task}-random",
        reference_scores=reference,
        view=TaskView("clip", env_id=env_id),
    )


def _cartpole_task(behaviour: str, description: str, reference: dict[str, float]) -> TaskSpec:
    from opal_pipeline.data import cartpole

    score = cartpole.CARTPOLE_SCORES[behaviour]
    return TaskSpec(
        name=f"cartpole-{behaviour}", family="cartpole", description=description,
        source="generated: open-ended continuous CartPole, 200-step runs under a uniform random force",
        generate=lambda steps, seed, noise: cartpole.generate_cartpole(steps, seed, score),
        make_env=lambda seed: cartpole.make_cartpole_env(score, seed),
        episode_steps=cartpole.EPISODE_STEPS,
        defaults=CARTPOLE_DEFAULTS,
        data_recipe="cartpole-open-random",
        gt_score=score,
        reference_scores=reference,
        view=TaskView("cartpole"),
    )


# --------------------------------------------------------------------------- D4RL-style levels

D4RL_LEVEL_STEPS = {"medium": 1_000_000, "expert": 1_000_000, "medium-expert": 2_000_000,
                    "medium-replay": 1_000_000}
"""Default sizes (D4RL's scripts): 1M rollouts, medium-expert 2M, medium-replay the whole buffer
(a buffer is never longer than the 1M steps of its run)."""


def _behaviour_task(task: str, level: str, description: str) -> TaskSpec:
    """A dataset of a trained SAC level (data/behaviour_library.py); its recipe names the
    shipped weights' hash, so retrained weights give new transitions keys."""
    from opal_pipeline.data import behaviour_library, d4rl_recipes

    spec = d4rl_recipes.get_behaviour_env(task)
    return TaskSpec(
        name=f"{task}-{level}", family="mujoco", description=description,
        source=f"generated: {spec.env_id} SAC {level} level (D4RL recipe, data/d4rl_recipes.py)",
        generate=lambda steps, seed, noise: behaviour_library.build(task, level, steps, seed),
        make_env=lambda seed: spec.make_env(seed),
        episode_steps=d4rl_recipes.MAX_PATH,
        defaults={**MUJOCO_REWARD_DEFAULTS, "dataset": {"steps": D4RL_LEVEL_STEPS[level]}},
        data_recipe=f"{task}-{level}@{behaviour_library.content_tag(task, level)}",
        reference_scores=behaviour_library.reference_scores(task),
        view=TaskView("clip", env_id=spec.env_id),
    )


def _behaviour_tasks() -> list[TaskSpec]:
    titles = {"hopper": "Hopper-v5, hop forward", "halfcheetah": "HalfCheetah-v5, run forward",
              "walker2d": "Walker2d-v5, walk forward"}
    what = {"medium": "1M sampled-action steps of the SAC policy at ~1/3 of expert return",
            "medium-replay": "SAC's replay buffer up to the medium checkpoint, as it is",
            "medium-expert": "the medium data then the expert data, 2M steps",
            "expert": "1M sampled-action steps of the SAC policy at the end of training"}
    pairs = [(t, lv) for t in ("hopper", "halfcheetah") for lv in what] + [("walker2d", "medium-replay")]
    return [_behaviour_task(t, lv, f"{titles[t]}: {what[lv]}") for t, lv in pairs]


# --------------------------------------------------------------------------- tasks needing data

def _needs_data(name: str) -> Callable[[int, int, float], TransitionDataset]:
    def generate(steps: int, seed: int, noise: float) -> TransitionDataset:
        raise DatasetError(f"task '{name}': its data cannot be generated here; {NEEDS_DATA}")

    return generate


def _make_kitchen_env(seed: int | None) -> gymnasium.Env:
    """FrankaKitchen-v1 (gymnasium-robotics) with its dict observation flattened in sorted-key
    order (as load_minari does).  With mujoco 4.0.1 its constructor fails (KITCHEN_ENV_ISSUE)
    unless gymnasium-robotics' joint helpers are patched to compare plain ints, done here."""
    from opal_pipeline.data.ingest import FlattenDictObservation
    from opal_pipeline.data.robotics import patch_joint_type_comparisons, quiet_import_gymnasium_robotics

    gymnasium_robotics = quiet_import_gymnasium_robotics()
    patch_joint_type_comparisons()

    gymnasium.register_envs(gymnasium_robotics)
    try:
        env = gymnasium.make("FrankaKitchen-v1", tasks_to_complete=["microwave", "kettle", "light switch",
                                                                    "slide cabinet"])
    except AssertionError as err:
        raise RuntimeError(f"FrankaKitchen-v1 does not construct here: {KITCHEN_ENV_ISSUE}") from err
    env = FlattenDictObservation(env)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env


KITCHEN_ENV_ISSUE = (
    "gymnasium_robotics.utils.mujoco_utils.get_joint_qpos asserts "
    "`joint_type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)` where joint_type is "
    "model.jnt_type[id], a numpy.int32; with mujoco 4.0.1 the pybind11 enum no longer compares equal "
    "from its side (mjJNT_HINGE == np.int32(3) is False, so `in` fails although np.int32(3) == "
    "mjJNT_HINGE is True), and the assertion fails on the first robot joint 'robot:panda0_joint1' "
    "(a hinge) inside FrankaRobot._get_obs during KitchenEnv.__init__ (gymnasium-robotics 1.4.2)"
)


def _flow_env(seed: int | None) -> gymnasium.Env:
    raise RuntimeError("flow-merge-random has no evaluation env here: the Flow/SUMO traffic simulator "
                       "is not installed (not on PyPI); score its policies elsewhere")


def _needs_data_task(name: str, family: str, description: str,
                     make_env: Callable[[int | None], gymnasium.Env], episode_steps: int,
                     defaults: dict[str, Any]) -> TaskSpec:
    return TaskSpec(name=name, family=family, description=description, source=NEEDS_DATA,
                    generate=_needs_data(name), make_env=make_env, episode_steps=episode_steps,
                    defaults=defaults, data_recipe=name, needs_data=True)


TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        _maze_task("maze2d-umaze", "umaze", "PointMaze U-maze, dense reward toward the far end of the U",
                   {"random": 48.120, "controller": 230.55}),
        _maze_task("maze2d-medium", "medium", "PointMaze medium maze, dense reward toward the goal cell (6, 6)",
                   {"random": 58.873, "controller": 496.41}, steps=2_000_000),
        _constrained_task(),
        _open_maze_task("ccw-orbit", "open arena: orbit the centre counter-clockwise at radius ~1 m",
                        {"random": -1.305, "controller": 1119.36}),
        _open_maze_task("cw-orbit", "open arena: orbit the centre clockwise at radius ~1 m",
                        {"random": 1.305, "controller": 1121.25}),
        _open_maze_task("digit2", "open arena: patrol a seven-segment digit '2'",
                        {"random": 47.318, "controller": 281.81}),
        _open_maze_task("top", "open arena: stay in the top row (y > 0.5)",
                        {"random": 68.471, "controller": 268.82}),
        _open_maze_task("z", "open arena: patrol a 'Z' shape", {"random": 57.046, "controller": 236.05}),
        _locomotion_task("halfcheetah-random", "halfcheetah", "HalfCheetah-v5 random-policy data, run forward",
                         {"random": -260.79}),
        _locomotion_task("hopper-random", "hopper", "Hopper-v5 random-policy data, hop forward",
                         {"random": 24.801}),
        _cartpole_task("balance", "open-ended CartPole: pole upright, cart near the centre",
                       {"random": 96.138}),
        _cartpole_task("windmill-cw", "open-ended CartPole: spin the pole clockwise, cart near the centre",
                       {"random": 23.615}),
        _cartpole_task("windmill-ccw", "open-ended CartPole: spin the pole counter-clockwise, cart centred",
                       {"random": -23.615}),
        _needs_data_task("kitchen-complete", "kitchen",
                         "Franka Kitchen, complete the microwave, kettle, light and slide-cabinet tasks",
                         _make_kitchen_env, 280, MUJOCO_REWARD_DEFAULTS),
        _needs_data_task("flow-merge-random", "flow", "Flow highway merge with random-policy data",
                         _flow_env, 750, MUJOCO_REWARD_DEFAULTS),
        *_behaviour_tasks(),
    )
}


# --------------------------------------------------------------------------- inline tasks

INLINE_KEYS = ("name", "env", "episode_steps", "env_kwargs")
"""An inline task entry of a workflow's `tasks:` (a mapping instead of a name)."""
NO_ENV = "none"
INLINE_EPISODE_STEPS = 1000
"""Episode length of an inline task that gives none and whose env records none."""


def inline_task(entry: dict[str, Any]) -> TaskSpec:
    """A TaskSpec from a resolved inline entry {name, env, episode_steps, env_kwargs}: env is a
    gymnasium id, 'ABSOLUTE_FILE.py:function' or 'none'; its data always comes from dataset.path
    (it has no generator, no ground-truth score of its own and no reference scores)."""
    name, env = str(entry["name"]), str(entry["env"])
    kwargs = dict(entry.get("env_kwargs") or {})
    steps = entry.get("episode_steps")

    def make_env(seed: int | None) -> gymnasium.Env:
        from opal_pipeline.evaluation.envs import make_inline_env

        return make_inline_env(env, kwargs, steps, seed)

    return TaskSpec(name=name, family="inline", description=f"inline task '{name}' (env: {env})",
                    source="dataset.path", generate=_needs_data(name),
                    make_env=None if env == NO_ENV else make_env,
                    episode_steps=int(steps or INLINE_EPISODE_STEPS), data_recipe=name, needs_data=True)


def get_task(ref: str | dict[str, Any]) -> TaskSpec:
    """A registered task by name, or an inline task from its resolved entry (a mapping)."""
    if isinstance(ref, dict):
        return inline_task(ref)
    try:
        return TASKS[ref]
    except KeyError:
        raise ValueError(f"unknown task '{ref}'; expected one of {sorted(TASKS)}") from None
