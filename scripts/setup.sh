#!/usr/bin/env bash
# Set up opal-pipe on a fresh machine: a virtual environment in .venv with every pinned
# dependency. torch goes first and pinned, so nothing resolves an open torch range to a
# multi-GB CUDA build. Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet torch==2.13.0
.venv/bin/python -m pip install --quiet -e '.[test]'
.venv/bin/python -c "import torch, ray, mlflow, gymnasium, gymnasium_robotics, mujoco; print('opal-pipe environment ready: torch', torch.__version__)"
