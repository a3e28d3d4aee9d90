"""Short GIF clips of the best policy per method: CartPole drawn with matplotlib, MuJoCo
rendered offscreen.

MuJoCo offscreen rendering needs a headless OpenGL: EGL (Mesa's libegl1 on Debian, set up
by scripts/setup.sh) by default, or OSMesa (libosmesa6) with MUJOCO_GL=osmesa. A machine with
neither gets a note in the report instead of a clip.
"""

from __future__ import annotations

import os
from pathlib import Path

import gymnasium
import numpy as np
from matplotlib.patches import Rectangle

from opal_pipeline.data.cartpole import HALF_LENGTH, TRACK_HALF_WIDTH
from opal_pipeline.data.tasks import get_task
from opal_pipeline.reporting.collect import SweepResults
from opal_pipeline.reporting.items import Item, slug
from opal_pipeline.reporting.style import figure_rgb, new_figure
from opal_pipeline.reporting.trajectories import best_cell, policy_of, rendered_rollout

MAX_FRAMES = 100
FPS = 20
SECTION = "policy clips"


def write_gif(frames: list[np.ndarray], path: Path, fps: int = FPS) -> Path:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path


class CartPoleDrawer:
    """Draws (x, x_dot, cos theta, sin theta, theta_dot) observations as a cart and pole."""

    def __init__(self, title: str) -> None:
        self.fig = new_figure(4.0, 2.2, layout=None)
        ax = self.fig.add_axes((0.02, 0.05, 0.96, 0.8))
        half = TRACK_HALF_WIDTH * 2
        ax.set_xlim(-half, half)
        ax.set_ylim(-1.3, 1.5)
        ax.set_aspect("equal")
        ax.axis("off")
        ax.plot([-TRACK_HALF_WIDTH, TRACK_HALF_WIDTH], [0, 0], color="gray", lw=1)
        ax.plot([-half, half], [0, 0], color="lightgray", lw=1, ls=":")
        self.cart = ax.add_patch(Rectangle((-0.25, -0.12), 0.5, 0.24, color="tab:blue"))
        (self.pole,) = ax.plot([], [], color="tab:orange", lw=4, solid_capstyle="round")
        self.text = ax.text(-half + 0.1, 1.35, "", fontsize=7, va="top")
        self.fig.suptitle(title, fontsize=8)

    def __call__(self, env: gymnasium.Env, obs: np.ndarray) -> np.ndarray:
        x, _, cos, sin, _ = (float(v) for v in obs[:5])
        self.cart.set_x(x - 0.25)
        self.pole.set_data([x, x + 2 * HALF_LENGTH * sin], [0.0, 2 * HALF_LENGTH * cos])
        return figure_rgb(self.fig)


def _mujoco_frame(env: gymnasium.Env, obs: np.ndarray) -> np.ndarray:
    raw = env.unwrapped
    frame = raw.mujoco_renderer.render("rgb_array")
    return np.ascontiguousarray(frame[::2, ::2])  # 240 x 240: a small GIF


def clip(results: SweepResults, task: str, method: str, out: Path) -> Item:
    spec = get_task(task)
    title = f"{task} / {method}"
    cell = best_cell(results.select(task=task, method=method, last_round=True))
    if cell is None:
        return Item(SECTION, title, note="policy missing")
    act = policy_of(cell).act
    steps = min(cell.experiment.settings.evaluation.max_steps or spec.episode_steps, spec.episode_steps)
    if spec.view.kind == "cartpole":
        render = CartPoleDrawer(f"{title} (seed {cell.experiment.seed})")
        every = max(1, steps // MAX_FRAMES)
    else:
        os.environ.setdefault("MUJOCO_GL", "egl")  # read when the offscreen context is made
        render = _mujoco_frame
        steps = min(steps, 3 * MAX_FRAMES)
        every = 3
    env = spec.make_env(None)
    try:
        path = rendered_rollout(env, act, cell.experiment.settings.evaluation.seed, steps, render, every)
    except Exception as err:  # no headless OpenGL here: say so instead of failing the report
        return Item(SECTION, title, note=f"could not render ({type(err).__name__}: {err}); "
                                         f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    finally:
        env.close()
    name = f"{slug('clip', task, method)}.gif"
    steps_run = len(path.observations) - 1
    return Item(SECTION, f"{title} (seed {cell.experiment.seed}, return {path.ret:.1f} over {steps_run} steps)",
                write_gif(path.frames, out / name))


def clips(results: SweepResults, out: Path) -> list[Item]:
    items = []
    for task in dict.fromkeys(c.experiment.task for c in results.cells):
        if not get_task(results.sweep.task_ref(task)).view.has_clips:  # e.g. inline tasks: no clips
            continue
        items += [clip(results, task, method, out) for method in results.columns]
    return items
