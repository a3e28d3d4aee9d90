"""Import gymnasium-robotics without its import-time notice about Adroit envs we never use."""

from __future__ import annotations

import contextlib
import io

import numpy as np
from types import ModuleType


def quiet_import_gymnasium_robotics() -> ModuleType:
    """`import gymnasium_robotics` with its stderr notice (farama_notifications) swallowed."""
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    return gymnasium_robotics


def _ndim(joint_type: int, free: int, ball: int) -> int:
    import mujoco

    if joint_type == int(mujoco.mjtJoint.mjJNT_FREE):
        return free
    if joint_type == int(mujoco.mjtJoint.mjJNT_BALL):
        return ball
    if joint_type not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
        raise ValueError(f"unknown MuJoCo joint type {joint_type}")
    return 1


def patch_joint_type_comparisons() -> None:
    """Make gymnasium-robotics 1.4.2's joint helpers work with mujoco >= 3.12.

    Its `get_joint_qpos`/`get_joint_qvel` (and the setters) test `model.jnt_type[i] in
    (mjJNT_HINGE, mjJNT_SLIDE)`; with mujoco 4 the pybind11 enum no longer equals a numpy
    int from its side, so FrankaKitchen-v1 fails an assertion while it builds. These
    replacements compare plain ints and are otherwise the library's own logic. Idempotent.
    """
    import mujoco
    from gymnasium_robotics.utils import mujoco_utils as mu

    if getattr(mu, "_opal_joint_patch", False):
        return

    def _joint(model, name):
        joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if joint_id == -1:
            raise ValueError(f"Joint with name '{name}' is not part of the model!")
        return joint_id, int(model.jnt_type[joint_id])

    def _span(model, name, on_qpos: bool) -> slice:
        joint_id, joint_type = _joint(model, name)
        if on_qpos:
            start, ndim = model.jnt_qposadr[joint_id], _ndim(joint_type, 7, 4)
        else:
            start, ndim = model.jnt_dofadr[joint_id], _ndim(joint_type, 6, 3)
        return slice(start, start + ndim)

    def _setter(on_qpos: bool):
        def set_joint(model, data, name, value):
            span = _span(model, name, on_qpos)
            value = np.array(value)
            ndim = span.stop - span.start
            if ndim > 1:
                assert value.shape == (ndim,), f"Value has incorrect shape {name}: {value}"
            (data.qpos if on_qpos else data.qvel)[span] = value
        return set_joint

    def get_joint_qpos(model, data, name):
        return data.qpos[_span(model, name, True)].copy()

    def get_joint_qvel(model, data, name):
        return data.qvel[_span(model, name, False)].copy()

    set_joint_qpos, set_joint_qvel = _setter(True), _setter(False)

    mu.get_joint_qpos, mu.get_joint_qvel = get_joint_qpos, get_joint_qvel
    mu.set_joint_qpos, mu.set_joint_qvel = set_joint_qpos, set_joint_qvel
    mu._opal_joint_patch = True
