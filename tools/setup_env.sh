#!/usr/bin/env bash
# Create (or update) the project's virtual environment with everything detic_memory needs.
# Idempotent: a second run only checks what is there. Used by `make test` and `make demo`.
# Also installs, for the tests only, Detic's code without its dependencies (requirements-detic.txt), and ROS 2's
# Python client for the live node (requirements-ros2.txt; ROS2=0 skips it, a sourced ROS 2 install is kept).
# By default every package but torch comes at the exact version of requirements-lock.txt (`make lock` writes it);
# torch is installed on its own, so that a torch already in the environment (e.g. a CUDA build) is kept.
#
#   VENV       where the environment lives            (default: .venv)
#   PYTHON     the interpreter that creates it        (default: python3)
#   TORCH_REQ  torch/torchvision to install if absent (default: torch==2.14.1 torchvision==0.29.1;
#              any torch>=1.13 with its matching torchvision works, e.g. a CUDA build)
#   LOCK       1 (default): install requirements-lock.txt, without resolving dependencies (the lock is complete);
#              0: the loose requirements.txt and requirements-test.txt (pip picks the versions), then centernet2
#              (CENTERNET2_REQ) and requirements-detic.txt without their dependencies. A package already
#              installed stays as it is in both cases when its version fits.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_REQ=${TORCH_REQ:-"torch==2.14.1 torchvision==0.29.1"}
PIP_FLAGS=${PIP_FLAGS:--q}
LOCK=${LOCK:-1}
LOCK_FILE=requirements-lock.txt
ROS_LOCK_FILE=requirements-ros2-lock.txt
CENTERNET2_REQ=${CENTERNET2_REQ:-centernet2==1.0.post20221121}

step() { echo "[setup] $*"; }

if [ ! -x "$VENV/bin/python" ]; then
  step "creating the virtual environment $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PY="$VENV/bin/python"

case "$LOCK" in
  1)
    # Before anything is installed: a lock that the requirement files have outgrown stops here, with a message.
    "$PY" tools/lock_requirements.py --check "$LOCK_FILE" --require "$CENTERNET2_REQ"
    "$PY" tools/lock_requirements.py --check "$ROS_LOCK_FILE" -r requirements-ros2.txt
    # torch's own requirements that the lock pins too (numpy, Pillow, ...) come at the lock's versions.
    TORCH_CONSTRAINTS="-c $LOCK_FILE"
    ;;
  0) TORCH_CONSTRAINTS= ;;
  *) echo "[setup] LOCK must be 1 or 0, not '$LOCK'" >&2; exit 2 ;;
esac

if "$PY" -c "import torch, torchvision" 2>/dev/null; then
  step "torch $("$PY" -c 'import torch; print(torch.__version__)') already installed"
else
  step "installing $TORCH_REQ"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS $TORCH_CONSTRAINTS $TORCH_REQ
fi

if [ "$LOCK" = 1 ]; then
  step "installing the pinned requirements ($LOCK_FILE, without resolving dependencies)"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS --no-deps -r "$LOCK_FILE"
else
  step "installing the pure-Python requirements (requirements.txt, requirements-test.txt)"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS -r requirements.txt -r requirements-test.txt
fi

step "checking detectron2"
"$PY" tools/install_detectron2.py

if "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('centernet') is None)"; then
  step "centernet2 already installed"
else
  step "installing $CENTERNET2_REQ without its dependencies (it pins opencv-python)"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS --no-deps "$CENTERNET2_REQ"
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
elif [ "$LOCK" = 1 ]; then
  step "installing ROS 2's Python client and messages for the live node ($ROS_LOCK_FILE, without resolving dependencies)"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS --no-deps -r "$ROS_LOCK_FILE"
else
  step "installing ROS 2's Python client and messages for the live node (requirements-ros2.txt)"
  # shellcheck disable=SC2086
  "$PY" -m pip install $PIP_FLAGS -r requirements-ros2.txt
fi

step "installing detic_memory itself (editable)"
"$PY" -m pip install $PIP_FLAGS --no-deps --no-build-isolation -e .

step "done: $("$PY" -c 'import detic_memory, detectron2; print("detic_memory", detic_memory.__version__, "| detectron2", detectron2.__version__)')"
