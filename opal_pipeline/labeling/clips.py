"""MuJoCo snippet clips for the labeling page, rendered offscreen ahead of the person.

A clip is one snippet's states drawn frame by frame (320x240, shadows and reflections off:
~50 frames/s with OSMesa on one core, ~10 with them on) and packed into one JPEG sprite
sheet of `SHEET_COLUMNS` frames per row; the page plays both clips of a pair from one clock.

Rendering runs in a child process (``python -m opal_pipeline.labeling.clips``): MUJOCO_GL is
read when mujoco is first imported, which the parent process has long done, and a GL crash
must not take the labeler down.  The child tries OSMesa, then EGL.  Requests and replies are
JSON lines on its stdin / stdout.

Locomotion observations drop the root x coordinate; it is rebuilt by integrating the root
x velocity (obs column nq - 1) over the env's dt, so the body moves over the checker floor
as it did in the data (exactly, up to Hopper's velocity clipping at +-10).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from opal_pipeline.store.atomic import atomic_output

WIDTH, HEIGHT = 320, 240
SHEET_COLUMNS = 10
JPEG_QUALITY = 75
GL_BACKENDS = ("osmesa", "egl")
CAMERA = {
    "HalfCheetah-v5": {"distance": 4.0, "elevation": -12.0, "azimuth": 90.0, "lookat_z": 0.4},
    "Hopper-v5": {"distance": 3.2, "elevation": -10.0, "azimuth": 90.0, "lookat_z": 1.0},
}


@dataclass(frozen=True)
class ClipJob:
    """Render next_observations[start:start+length] of `dataset` in `env_id` into `out`."""

    env_id: str
    dataset: str
    start: int
    length: int
    out: str

    def to_json(self) -> str:
        return json.dumps(self.__dict__, sort_keys=True)


def sheet_geometry(frames: int) -> tuple[int, int]:
    """(columns, rows) of a sprite sheet holding `frames` frames."""
    columns = min(frames, SHEET_COLUMNS)
    return columns, math.ceil(frames / columns)


def locomotion_states(next_observations: np.ndarray, nq: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (L, nq), qvel (L, nv)) of L locomotion observations; root x integrated from 0."""
    obs = np.asarray(next_observations, dtype=np.float64)
    qvel = obs[:, nq - 1:]
    x = np.cumsum(qvel[:, 0]) * dt
    qpos = np.concatenate([x[:, None], obs[:, : nq - 1]], axis=1)
    return qpos, qvel


class _Renderer:
    """One env's model and an offscreen renderer (child process only)."""

    def __init__(self, env_id: str):
        import gymnasium
        import mujoco

        self.mujoco = mujoco
        env = gymnasium.make(env_id).unwrapped
        self.model, self.data = env.model, env.data
        self.dt = float(env.dt)
        self.env = env
        self.renderer = mujoco.Renderer(self.model, HEIGHT, WIDTH)
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        settings = CAMERA.get(env_id, {"distance": 4.0, "elevation": -15.0, "azimuth": 90.0, "lookat_z": 0.5})
        camera.distance = settings["distance"]
        camera.elevation = settings["elevation"]
        camera.azimuth = settings["azimuth"]
        self.camera = camera
        self.lookat_z = settings["lookat_z"]

    def frames(self, next_observations: np.ndarray) -> list[np.ndarray]:
        mujoco = self.mujoco
        qpos, qvel = locomotion_states(next_observations, self.model.nq, self.dt)
        images = []
        for t in range(len(qpos)):
            self.data.qpos[:] = qpos[t]
            self.data.qvel[:] = qvel[t]
            mujoco.mj_forward(self.model, self.data)
            self.camera.lookat[:] = (self.data.xpos[1, 0], 0.0, self.lookat_z)  # follow the torso in x
            self.renderer.update_scene(self.data, camera=self.camera)
            flags = self.renderer.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            images.append(self.renderer.render().copy())
        return images


def write_sheet(images: list[np.ndarray], out: Path) -> None:
    """Pack frames (H, W, 3) uint8 into one JPEG sprite sheet at `out`, atomically."""
    from PIL import Image

    columns, rows = sheet_geometry(len(images))
    sheet = Image.new("RGB", (columns * WIDTH, rows * HEIGHT), (255, 255, 255))
    for i, image in enumerate(images):
        sheet.paste(Image.fromarray(image), ((i % columns) * WIDTH, (i // columns) * HEIGHT))
    with atomic_output(out) as tmp:
        sheet.save(tmp, format="JPEG", quality=JPEG_QUALITY)


def _worker_main() -> None:  # pragma: no cover - runs in the child process
    """Serve ClipJob lines from stdin; reply one JSON line per job on the original stdout."""
    replies = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # library chatter goes to stderr, never into the reply stream
    from opal_pipeline.data.schema import read_parquet

    renderers: dict[str, _Renderer] = {}
    datasets: dict[str, np.ndarray] = {}
    try:  # fail now, not at the first job, when this GL backend cannot make a context
        import mujoco

        probe = mujoco.GLContext(16, 16)
        probe.make_current()
    except Exception as err:
        replies.write(json.dumps({"ready": False, "error": f"{type(err).__name__}: {err}"}) + "\n")
        replies.flush()
        os._exit(1)
    replies.write(json.dumps({"ready": True, "gl": os.environ.get("MUJOCO_GL", "")}) + "\n")
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            job = ClipJob(**json.loads(line))
            if job.dataset not in datasets:
                datasets[job.dataset] = read_parquet(Path(job.dataset)).next_observations
            if job.env_id not in renderers:
                renderers[job.env_id] = _Renderer(job.env_id)
            states = datasets[job.dataset][job.start: job.start + job.length]
            write_sheet(renderers[job.env_id].frames(states), Path(job.out))
            replies.write(json.dumps({"ok": True, "out": job.out, "frames": len(states)}) + "\n")
        except Exception as err:  # one bad job must not stop the worker
            replies.write(json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}) + "\n")
    replies.flush()
    os._exit(0)  # skip GL teardown in atexit handlers (OSMesa's free() complains at exit)


class ClipRenderer:
    """The parent's side: a child render process, started on first use, restarted with the
    next GL backend when it cannot start.  `render(job)` blocks; call it from one thread."""

    def __init__(self) -> None:
        self._process: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self.backend = ""
        self.error = ""

    def _start(self) -> subprocess.Popen:
        errors = []
        for backend in GL_BACKENDS:
            env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
            process = subprocess.Popen([sys.executable, "-m", "opal_pipeline.labeling.clips"], env=env,
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                       text=True, bufsize=1)
            first = process.stdout.readline()
            status = json.loads(first) if first.strip() else {"error": "the render process did not start"}
            if status.get("ready"):
                self.backend = backend
                return process
            errors.append(f"{backend}: {status.get('error')}")
            process.kill()
            process.wait()
        raise RuntimeError("no offscreen GL backend works here (" + "; ".join(errors) + "); install "
                           "libosmesa6 or libegl1 (scripts/setup.sh does, as root)")

    @staticmethod
    def _ask(process: subprocess.Popen, job: ClipJob) -> dict[str, Any]:
        process.stdin.write(job.to_json() + "\n")
        process.stdin.flush()
        reply = process.stdout.readline()
        if not reply:
            raise RuntimeError("the render process died")
        return json.loads(reply)

    def render(self, job: ClipJob) -> None:
        """Render `job` (raises RuntimeError with the child's message when it fails)."""
        with self._lock:
            if self._process is None or self._process.poll() is not None:
                self._process = self._start()
            try:
                reply = self._ask(self._process, job)
            except (RuntimeError, BrokenPipeError, OSError) as err:
                self._process = None
                raise RuntimeError(f"clip {job.out}: {err}") from None
            if not reply.get("ok"):
                raise RuntimeError(f"clip {job.out}: {reply.get('error')}")

    def close(self) -> None:
        with self._lock:
            if self._process is not None and self._process.poll() is None:
                self._process.stdin.close()
                try:
                    self._process.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self._process.kill()
                    self._process.wait()
            self._process = None


if __name__ == "__main__":  # pragma: no cover
    _worker_main()
