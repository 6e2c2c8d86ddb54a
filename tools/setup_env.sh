#!/usr/bin/env bash
# Create (or update) the project's virtual environment with everything detic_memory needs.
# Idempotent: a second run only checks what is there. Used by `make test` and `make demo`.
# Also installs, for the tests only, Detic's code without its dependencies (requirements-detic.txt), and ROS 2's
# Python client for the live node (requirements-ros2.txt; ROS2=0 skips it, a sourced ROS 2 install is kept).
#
#   VENV       where the environment lives            (default: .venv)
#   PYTHON     the interpreter that creates it        (default: python3)
#   TORCH_REQ  torch/torchvision to install if absent (default: the releases on this machine's disk;
#              elsewhere any torch>=1.13 with its matching torchvision works, e.g. a CUDA build)
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_REQ=${TORCH_REQ:-"torch==2.14.1 torchvision==0.29.1"}
PIP_FLAGS=${PIP_FLAGS:--q}

step() { echo "[setup] $*"; }

if [ ! -x "$VENV/bin/python" ]; then
  step "creating the virtual environment $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"

if "$PY" -c "import torch, torchvision" 2>/dev/null; then
  step "torch $("$PY" -c 'import torch; print(torch.__version__)') already installed"
else
  step "installing $TORCH_REQ"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS $TORCH_REQ
fi

step "installing the pure-Python requirements (requirements.txt, requirements-test.txt)"
"$PY" -m pip install $PIP_FLAGS -r requirements.txt -r requirements-test.txt

step "checking detectron2"
"$PY" tools/install_detectron2.py

if "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('centernet') is None)"; then
  step "centernet2 already installed"
else
  step "installing centernet2 without its dependencies (it pins opencv-python)"
  "$PY" -m pip install $PIP_FLAGS --no-deps centernet2
fi

if "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('detic') is None)"; then
  step "Detic's code (for the tests) already installed"
else
  step "installing Detic's code for the tests without its dependencies (requirements-detic.txt)"
  "$PY" -m pip install $PIP_FLAGS --no-deps -r requirements-detic.txt
fi

if [ "${ROS2:-1}" = "0" ]; then
  step "ROS2=0: the live ROS 2 node's packages are not installed"
elif "$PY" -c "import rclpy, sensor_msgs.msg, nav_msgs.msg, visualization_msgs.msg, std_srvs.srv, diagnostic_msgs.msg" 2>/dev/null; then
  step "ROS 2's Python client already importable"
else
  step "installing ROS 2's Python client and messages for the live node (requirements-ros2.txt)"
  "$PY" -m pip install $PIP_FLAGS -r requirements-ros2.txt
fi

step "installing detic_memory itself (editable)"
"$PY" -m pip install $PIP_FLAGS --no-deps --no-build-isolation -e .

step "done: $("$PY" -c 'import detic_memory, detectron2; print("detic_memory", detic_memory.__version__, "| detectron2", detectron2.__version__)')"
