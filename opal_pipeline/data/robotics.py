"""Import gymnasium-robotics without its import-time notice about Adroit envs we never use."""

from __future__ import annotations

import contextlib
import io
from types import ModuleType


def quiet_import_gymnasium_robotics() -> ModuleType:
    """`import gymnasium_robotics` with its stderr notice (farama_notifications) swallowed."""
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics
    return gymnasium_robotics
