"""Is our PointMaze as hard as D4RL's? D4RL's own reference measurement, rerun in our env.

    python scripts/maze_reference_check.py [--episodes 100] [--out FILE.md]

D4RL's maze2d reference scores (`d4rl/infos.py`, `d4rl/pointmaze/__init__.py:207-232`) are the
mean return over 100 episodes of the noise-free waypoint controller
(`scripts/reference_scores/maze2d_controller.py`: `env._max_episode_steps` steps from
`env.reset()`, heading for the env's fixed goal) and of a uniform random policy
(`generate_ref_min_score.py`). This runs the same two measurements in opal-pipe's evaluation env
(`data/maze2d.Maze2dEvalEnv`, the env every policy of Tables 1 and 2 is scored in), with
`D4RLWaypointController` (D4RL's controller, ported rule for rule), for the dense reward the
paper uses and for D4RL's sparse one (1 within 0.5 m of the goal). It then sets the paper's
Table 1 GT return beside D4RL's controller and our committed GT returns (paper protocol, 50,000
buffer; `docs/results/data/*.csv`, one row per seed) beside ours. Nothing is trained.
"""

from __future__ import annotations

import argparse
import copy
import csv
import sys
from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from opal_pipeline.data import maze2d  # noqa: E402
from opal_pipeline.data.waypoint_controller import D4RLWaypointController  # noqa: E402

D4RL_REFERENCE = {  # d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE, the v1 envs
    "umaze": {"dense": (68.537689, 193.66285642381482), "sparse": (23.85, 161.86)},
    "medium": {"dense": (44.264742, 297.4552547777125), "sparse": (13.13, 277.39)},
}
SPARSE_RADIUS = 0.5  # d4rl/pointmaze/maze_model.py:197
PAPER_GT_SOURCE = ROOT / "opal_pipeline" / "reporting" / "paper_values.csv"
RESULTS_DATA = ROOT / "docs" / "results" / "data"


def episode(env, spec, act, seed: int) -> tuple[float, float, int]:
    """(dense return, sparse return, first step within SPARSE_RADIUS or the horizon)."""
    obs, _ = env.reset(seed=seed)
    dense, sparse, first = 0.0, 0.0, spec.episode_length
    for t in range(spec.episode_length):
        obs, reward, _, _, info = env.step(act(obs))
        dense += reward
        if info["distance"] <= SPARSE_RADIUS:
            sparse += 1.0
            first = min(first, t)
    return dense, sparse, first


D4RL_MODEL = {  # d4rl/pointmaze/maze_model.py:33-80 (point_maze) and :190-223 (step, clip_velocity)
    "ball mass (kg)": 4.18879, "motor gear": 100.0, "joint damping": 1.0, "timestep (s)": 0.01,
    "integrator": "Euler", "contact condim": 1, "friction": 0.5, "contact margin": 0.002,
    "velocity clip (m/s)": 5.0,
}


def model_parameters(model) -> dict[str, object]:
    """The ball's physical parameters in `model`, named as in D4RL_MODEL."""
    ball = int(np.argmax(model.body_mass))
    return {"ball mass (kg)": round(float(model.body_mass[ball]), 5),
            "motor gear": float(model.actuator_gear[0, 0]), "joint damping": float(model.dof_damping[0]),
            "timestep (s)": float(model.opt.timestep),
            "integrator": mujoco.mjtIntegrator(model.opt.integrator).name.removeprefix("mjINT_").capitalize(),
            "contact condim": int(model.geom_condim.max()), "friction": float(model.geom_friction[0, 0]),
            "contact margin": float(model.geom_margin[0]), "velocity clip (m/s)": maze2d.VELOCITY_LIMIT}


def variant_model(maze: str, variant: str):
    """A private copy of the maze's model changed by `variant`: "as is"; "D4RL ball offset"
    (D4RL builds the ball's body at (1.2, 1.2) and the walls at (row + 1, col + 1), so the ball
    sits 0.2 m off its qpos toward +row and +col: +x and -y here); "explicit Euler damping"
    (MuJoCo 2.0's Euler, which did not integrate damping implicitly)."""
    model = copy.deepcopy(maze2d.compiled_maze_model(maze2d.get_maze(maze).maze_map))
    if variant == "D4RL ball offset":
        model.body_pos[int(np.argmax(model.body_mass))] = [0.2, -0.2, 0.0]
    elif variant == "explicit Euler damping":
        model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    elif variant != "as is":
        raise ValueError(f"unknown variant {variant!r}")
    return model


VARIANTS = ("as is", "D4RL ball offset", "explicit Euler damping")


def measure(maze: str, episodes: int, model=None) -> dict[str, tuple[float, float]]:
    """{"controller dense": (mean, s.e.), ...} over `episodes` resets (seeds 0.. and 1000..);
    "controller steps to goal" holds (median, 0). `model`: run on this MjModel instead."""
    spec = maze2d.get_maze(maze)
    env = maze2d.make_maze2d_eval_env(maze, 0)
    if model is not None:
        env._model, env._data = model, mujoco.MjData(model)
    rng = np.random.default_rng(0)
    runs: dict[str, list[float]] = {key: [] for key in
                                    ("controller dense", "controller sparse", "controller steps to goal",
                                     "random dense", "random sparse")}
    for e in range(episodes):
        controller = D4RLWaypointController(spec.maze_map, np.random.default_rng(e))

        def drive(obs: np.ndarray) -> np.ndarray:
            return controller.get_action(obs[:2], obs[2:4], spec.goal_xy)[0].astype(np.float32)

        dense, sparse, first = episode(env, spec, drive, e)
        runs["controller dense"].append(dense)
        runs["controller sparse"].append(sparse)
        runs["controller steps to goal"].append(first)
        dense, sparse, _ = episode(env, spec, lambda obs: rng.uniform(-1, 1, 2).astype(np.float32), 1000 + e)
        runs["random dense"].append(dense)
        runs["random sparse"].append(sparse)
    env.close()
    stats = {key: (float(np.mean(v)), float(np.std(v) / np.sqrt(len(v)))) for key, v in runs.items()}
    stats["controller steps to goal"] = (float(np.median(runs["controller steps to goal"])), 0.0)
    return stats


def paper_gt() -> dict[str, float]:
    with PAPER_GT_SOURCE.open() as f:
        return {row["task"]: float(row["value"]) for row in csv.DictReader(f)
                if row["table"] == "table1" and row["algorithm"] == "awr" and row["column"] == "gt"}


def our_gt() -> dict[str, list[float]]:
    """{task: [raw GT return per seed]} from the committed paper-protocol, 50,000-buffer rows."""
    by_seed: dict[tuple[str, str], float] = {}
    for path in sorted(RESULTS_DATA.glob("*.csv")):
        with path.open() as f:
            for row in csv.DictReader(f):
                if (row["method"] == "gt" and row["protocol"] == "paper" and row["replay_buffer"] == "50000"
                        and row["task"].startswith("maze2d-") and row["rl_updates"] == "400"):
                    by_seed.setdefault((row["task"], row["seed"]), float(row["raw_return"]))
    out: dict[str, list[float]] = {}
    for (task, _), value in sorted(by_seed.items()):
        out.setdefault(task, []).append(value)
    return out


def report(episodes: int) -> str:
    paper, ours = paper_gt(), our_gt()
    lines = [
        "| maze | reward | D4RL controller | our controller | ratio | D4RL random | our random | "
        "our controller's median steps to within 0.5 m |",
        "|---|---|---|---|---|---|---|---|",
    ]
    controller_dense: dict[str, tuple[float, float]] = {}  # the "as is" model's, reused below
    for maze in ("umaze", "medium"):
        scores = measure(maze, episodes)
        controller_dense[maze] = scores["controller dense"]
        for reward in ("dense", "sparse"):
            low, high = D4RL_REFERENCE[maze][reward]
            mean, se = scores[f"controller {reward}"]
            rmean, rse = scores[f"random {reward}"]
            steps = scores["controller steps to goal"][0] if reward == "dense" else None
            lines.append(f"| {maze} | {reward} | {high:.1f} | {mean:.1f} ± {se:.1f} | {mean / high:.2f} | "
                         f"{low:.1f} | {rmean:.1f} ± {rse:.1f} | {'' if steps is None else f'{steps:.0f} of {maze2d.get_maze(maze).episode_length}'} |")
    lines += ["", "| maze | paper GT (Table 1) | paper GT / D4RL controller | our GT (seeds) | our GT / our controller |",
              "|---|---|---|---|---|"]
    for maze in ("umaze", "medium"):
        task = f"maze2d-{maze}"
        gts = ours.get(task, [])
        high = D4RL_REFERENCE[maze]["dense"][1]
        mean = float(np.mean(gts)) if gts else float("nan")
        lines.append(f"| {maze} | {paper[task]:.1f} | {paper[task] / high:.2f} | {mean:.1f} ({len(gts)}) | "
                     f"{mean / controller_dense[maze][0]:.2f} |")
    ours_model = model_parameters(maze2d.compiled_maze_model(maze2d.get_maze("medium").maze_map))
    lines += ["", "| parameter | D4RL | ours |", "|---|---|---|"]
    lines += [f"| {name} | {D4RL_MODEL[name]} | {ours_model[name]} |" for name in D4RL_MODEL]
    lines += ["", "| maze | model | our controller, dense (± s.e.) | D4RL controller |", "|---|---|---|---|"]
    for maze in ("umaze", "medium"):
        for variant in VARIANTS:
            mean, se = (controller_dense[maze] if variant == "as is"
                        else measure(maze, episodes, variant_model(maze, variant))["controller dense"])
            lines.append(f"| {maze} | {variant} | {mean:.1f} ± {se:.1f} | {D4RL_REFERENCE[maze]['dense'][1]:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, default=None, help="write the tables here (Markdown)")
    args = parser.parse_args()
    text = report(args.episodes)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
