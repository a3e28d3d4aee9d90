"""Tests for the task registry: every generated task makes a valid tiny dataset and its
evaluation env resets and steps; the supervisors' scores have the intended signs."""

from __future__ import annotations

import numpy as np
import pytest

from opal_pipeline.data import behaviour_library, behaviours, cartpole
from opal_pipeline.data.schema import DatasetError, TransitionDataset, from_table, to_table
from opal_pipeline.data.tasks import TASKS, get_task

GENERATED = [name for name, task in TASKS.items()
             if not task.needs_data and not behaviour_library.untrained(name)]  # untrained: test_d4rl_recipes
NEW_TASKS = ["maze2d-medium", "maze2d-medium-constrained", "open-maze-ccw-orbit", "open-maze-cw-orbit",
             "open-maze-digit2", "open-maze-top", "open-maze-z", "halfcheetah-random", "hopper-random",
             "cartpole-balance", "cartpole-windmill-cw", "cartpole-windmill-ccw", "kitchen-complete",
             "flow-merge-random"]


def test_registry_holds_every_task_with_defaults_and_references():
    assert set(NEW_TASKS) <= set(TASKS)
    for name in GENERATED:
        task = TASKS[name]
        assert task.reference_scores.get("random") is not None, name
        assert task.episode_steps > 0
        assert "reward" in task.defaults
    assert TASKS["halfcheetah-random"].defaults["reward"] == {
        "initial_pairs": 50, "queries_per_round": 10, "initial_epochs": 5, "epochs_per_round": 1}
    assert TASKS["maze2d-medium"].defaults["reward"]["initial_pairs"] == 5
    assert TASKS["maze2d-medium"].defaults["reward"]["queries_per_round"] == 1
    assert TASKS["cartpole-balance"].default_steps == 200_000


@pytest.mark.mujoco
@pytest.mark.parametrize("name", GENERATED)
def test_each_task_generates_a_tiny_valid_dataset(name):
    task = get_task(name)
    data = task.generate(400, 0, 0.5)
    assert isinstance(data, TransitionDataset)
    assert 200 <= len(data) <= 400
    back = from_table(to_table(data), source="roundtrip")  # the Parquet schema holds it
    np.testing.assert_array_equal(back.observations, data.observations)
    assert np.isfinite(data.gt_rewards).all() and data.gt_rewards.std() > 0
    ends = data.episode_ends()
    assert (data.terminals | data.timeouts)[:-1][ends[:-1]].all()  # every episode but the last ends flagged
    inside = ~ends
    np.testing.assert_array_equal(data.next_observations[:-1][inside[:-1]],
                                  data.observations[1:][inside[:-1]])
    if task.gt_score is not None:
        np.testing.assert_allclose(task.relabel(data).gt_rewards, data.gt_rewards, rtol=1e-6)


def test_open_maze_tasks_share_their_transitions():
    names = [n for n in TASKS if n.startswith("open-maze-")]
    assert len({TASKS[n].data_recipe for n in names}) == 1
    datasets = [TASKS[n].generate(300, 3, 0.5) for n in names]
    for other in datasets[1:]:
        np.testing.assert_array_equal(other.observations, datasets[0].observations)
        np.testing.assert_array_equal(other.actions, datasets[0].actions)
    assert TASKS["maze2d-medium"].data_recipe == TASKS["maze2d-medium-constrained"].data_recipe
    assert len({TASKS[n].data_recipe for n in TASKS if n.startswith("cartpole-")}) == 1


@pytest.mark.mujoco
@pytest.mark.parametrize("name", GENERATED)
def test_eval_envs_reset_and_step(name):
    task = get_task(name)
    env = task.make_env(0)
    try:
        obs, _ = env.reset(seed=1)
        assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
        obs2, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert obs2.dtype == np.float32 and np.isfinite(reward)
        data = task.generate(300, 0, 0.5)
        assert obs.shape == (data.obs_dim,) and env.action_space.shape == (data.act_dim,)
    finally:
        env.close()


@pytest.mark.mujoco
def test_maze_eval_env_reward_is_the_task_score():
    task = get_task("maze2d-medium-constrained")
    env = task.make_env(0)
    obs, _ = env.reset(seed=2)
    action = np.array([0.3, -0.7], dtype=np.float32)
    nxt, reward, *_ = env.step(action)
    expected = task.gt_score(obs[None], action[None], nxt[None])[0]
    assert reward == pytest.approx(float(expected), rel=1e-5, abs=1e-6)
    env.close()


def test_needs_data_tasks_raise_a_clear_error():
    for name in ("kitchen-complete", "flow-merge-random"):
        with pytest.raises(DatasetError, match="needs data: supply a Minari/D4RL file via dataset.path"):
            TASKS[name].generate(10, 0, 0.5)
    with pytest.raises(RuntimeError, match="no evaluation env"):
        TASKS["flow-merge-random"].make_env(0)


@pytest.mark.mujoco
def test_kitchen_eval_env_resets_and_steps():
    """FrankaKitchen-v1 builds and steps with mujoco 4.0.1 thanks to robotics.patch_joint_type_comparisons
    (gymnasium-robotics 1.4.2 compares joint-type enums to numpy ints, which mujoco >= 3.12 breaks)."""
    env = TASKS["kitchen-complete"].make_env(0)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.ndim == 1 and obs.shape[0] > 59
    obs2, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert obs2.shape == obs.shape and np.isfinite(obs2).all() and np.isfinite(reward)
    env.close()


# ------------------------------------------------------------------ supervisor signs


def _circle(direction: float, radius: float = 1.0, n: int = 200) -> np.ndarray:
    """(n, 4) states moving around a circle at 2 m/s; direction +1 = counter-clockwise."""
    angle = direction * np.linspace(0, 2 * np.pi, n, endpoint=False)
    speed = 2.0
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    vx, vy = -direction * speed * np.sin(angle), direction * speed * np.cos(angle)
    return np.stack([x, y, vx, vy], axis=1).astype(np.float32)


def _score(name: str, next_obs: np.ndarray) -> np.ndarray:
    n = len(next_obs)
    return TASKS[name].gt_score(np.zeros_like(next_obs), np.zeros((n, 2), np.float32), next_obs)


def test_orbit_scores_have_the_signs_of_the_rotation():
    ccw, cw = _circle(+1.0), _circle(-1.0)
    assert (_score("open-maze-ccw-orbit", ccw) > 0).all()
    assert (_score("open-maze-ccw-orbit", cw) < 0).all()
    assert (_score("open-maze-cw-orbit", cw) > 0).all()
    # the preferred radius band: same angular speed, 1 m scores above 0.3 m
    small = _circle(+1.0, radius=0.3)
    small[:, 2:] *= 0.3
    assert _score("open-maze-ccw-orbit", ccw).mean() > _score("open-maze-ccw-orbit", small).mean()


def test_stroke_scores_prefer_moving_along_the_shape():
    along = np.array([[x, 1.0, 1.5, 0.0] for x in np.linspace(-1, 1, 20)], np.float32)  # top bar of '2'
    off = along.copy()
    off[:, 1] = -1.4  # far from the top bar and from the bottom bar (at y = -1) by 0.4
    parked = along.copy()
    parked[:, 2:] = 0.0
    for name in ("open-maze-digit2", "open-maze-z"):
        assert _score(name, along).mean() > 0.9
        assert _score(name, along).mean() > _score(name, off).mean() * 5
        assert np.allclose(_score(name, parked), 0.0)
    # the Z's diagonal is on the Z but not on the 2 (whose middle bar is horizontal)
    diagonal = np.array([[0.6, 0.4, 1.5, 1.0], [-0.6, -0.4, 1.5, 1.0]], np.float32)  # on y = 2x/3
    assert (_score("open-maze-z", diagonal) > 0.99).all()
    assert (_score("open-maze-digit2", diagonal) < 0.2).all()


def test_top_score_prefers_the_top_row():
    top = np.array([[0.0, 1.0, 0, 0]], np.float32)
    bottom = np.array([[0.0, -1.0, 0, 0]], np.float32)
    assert _score("open-maze-top", top)[0] > 0.99 and _score("open-maze-top", bottom)[0] < 0.01


def test_constraint_region_is_penalised_and_the_goal_rewarded():
    inside = np.array([[-0.5, 0.5, 0, 0]], np.float32)  # the centre of cell (3, 3)
    beside = np.array([[0.5, 0.5, 0, 0]], np.float32)  # cell (3, 4): free, outside the region
    goal = np.array([[2.5, -2.5, 0, 0]], np.float32)  # cell (6, 6)
    assert behaviours.in_constraint_region(inside[:, :2])[0]
    assert not behaviours.in_constraint_region(beside[:, :2])[0]
    name = "maze2d-medium-constrained"
    assert _score(name, inside)[0] < 0 < _score(name, beside)[0] < _score(name, goal)[0]
    plain = TASKS["maze2d-medium"].gt_score(None, None, beside)[0]
    assert _score(name, beside)[0] == pytest.approx(plain)
    assert _score(name, inside)[0] == pytest.approx(TASKS["maze2d-medium"].gt_score(None, None, inside)[0] - 1.0)


def _pole(theta: np.ndarray, theta_dot: np.ndarray, x: float = 0.0) -> np.ndarray:
    n = len(theta)
    return np.stack([np.full(n, x), np.zeros(n), np.cos(theta), np.sin(theta), theta_dot], 1).astype(np.float32)


def test_cartpole_scores():
    up, down = _pole(np.zeros(1), np.zeros(1)), _pole(np.full(1, np.pi), np.zeros(1))
    far = _pole(np.zeros(1), np.zeros(1), x=5.0)
    act = np.zeros((1, 1), np.float32)
    bal = cartpole.balance_score
    assert bal(up, act, up)[0] == pytest.approx(1.0)
    assert bal(up, act, down)[0] == pytest.approx(0.0, abs=1e-6)
    assert bal(up, act, far)[0] < 0.1
    spin_cw = _pole(np.linspace(0, 6, 10), np.full(10, 8.0))  # theta_dot > 0: clockwise
    cw, ccw = TASKS["cartpole-windmill-cw"].gt_score, TASKS["cartpole-windmill-ccw"].gt_score
    assert (cw(spin_cw, act, spin_cw) > 0).all() and (ccw(spin_cw, act, spin_cw) < 0).all()


def test_cartpole_dynamics_match_gymnasium_cartpole():
    import gymnasium

    env = gymnasium.make("CartPole-v1").unwrapped
    env.reset(seed=0)
    state = np.array(env.state, dtype=np.float64)[None]
    for action in [1, 0, 0, 1, 1, 1, 0]:
        env.step(action)
        state = cartpole.cartpole_step(state, np.array([1.0 if action else -1.0]))
        np.testing.assert_allclose(state[0], np.array(env.state, dtype=np.float64), rtol=1e-5, atol=1e-6)


def test_cartpole_generation_rounds_to_whole_runs_and_lets_the_pole_swing():
    data = cartpole.generate_cartpole(1_050, 0, cartpole.balance_score)
    assert len(data) == 1_000 and len(np.unique(data.episode_ids)) == 5
    assert data.timeouts.sum() == 5 and not data.terminals.any()
    np.testing.assert_allclose(np.hypot(data.observations[:, 2], data.observations[:, 3]), 1.0, atol=1e-5)
    assert (data.observations[:, 2] < 0).any()  # the pole falls below the track


def test_every_task_declares_how_it_is_shown():
    from opal_pipeline.data.maze2d import get_maze
    from opal_pipeline.data.tasks import TASKS
    from opal_pipeline.labeling.views import view_kind

    kinds = {}
    for name, spec in TASKS.items():
        view = spec.view
        assert view.kind in ("maze", "clip", "cartpole", "series"), name
        if view.kind == "maze":
            get_maze(view.maze)  # a layout the maze code knows
        if view.kind == "clip":
            assert view.env_id.endswith("-v5"), name
        kinds[name] = view_kind(name)[0]
    assert kinds["maze2d-umaze"] == "maze" and TASKS["maze2d-umaze"].view.goal
    assert kinds["open-maze-top"] == "maze" and not TASKS["open-maze-top"].view.goal  # no goal to draw
    assert TASKS["maze2d-medium-constrained"].view.blocked
    assert kinds["halfcheetah-random"] == kinds["hopper-medium"] == "clip"  # D4RL levels too, not only random
    assert kinds["cartpole-balance"] == "cartpole"
