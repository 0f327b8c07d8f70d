#!/usr/bin/env bash
# Create .venv (if missing) and install CHIP with its pinned stack. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
python -m pip install -q --upgrade pip setuptools wheel
# torch first and pinned: a bare `torch` would pull a multi-GB CUDA build
python -m pip install -q "torch==2.13.0"
python -m pip install -q -e ".[data,dev]"
python -c "import chip, mujoco, mujoco_warp, warp, rsl_rl, torch; print('chip env ready: torch', torch.__version__, '| mujoco', mujoco.__version__)"
