# Two commands for a new user: `make demo` and `make test`. Both install what is missing first.
# `make test-fast` runs the tests not marked slow (trainings, end-to-end tool runs, fresh processes, whole R50 and
# Detic models). Without CUDA the tests
# marked cuda are deselected (tests/conftest.py); `bash tools/check_device.sh` runs them on a machine with a GPU.
#
# Pinned installs: `make install` installs requirements-lock.txt, every package at the version it was locked at,
# without resolving dependencies. `LOCK=0` installs the loose requirements*.txt instead (on a new venv: `rm -rf
# .venv` first, as the stamp below keeps an installed venv). The lock leaves out torch, torchvision and what only
# they require (a CUDA build's nvidia-*, cuda-* and triton packages, sympy, ...): tools/setup_env.sh installs torch
# from TORCH_REQ only when none is importable, so a torch of your own (e.g. a CUDA build) is never replaced.
# `make lock` installs the loose requirements into the venv (what is installed and still fits stays) and
# rewrites requirements-lock.txt and requirements-ros2-lock.txt from it (tools/lock_requirements.py); `rm -rf .venv && make lock` locks the
# newest versions the requirement files allow.
VENV ?= .venv
PY := $(VENV)/bin/python
LOCK ?= 1
export VENV LOCK
STAMP := $(VENV)/.detic_memory_setup
PYTEST_ARGS ?=
# the tests not marked slow run in TEST_WORKERS pytest-xdist processes of one torch thread each (tests/conftest.py);
# the slow ones (trainings, the ROS 2 node, fresh processes, timing-sensitive runs) one at a time after them.
TEST_WORKERS ?= 2

.PHONY: install lock test test-fast lint demo clean

install: $(STAMP)

$(STAMP): tools/setup_env.sh tools/install_detectron2.py tools/lock_requirements.py setup.py requirements-lock.txt \
		requirements-ros2-lock.txt \
		requirements.txt requirements-test.txt requirements-detic.txt requirements-ros2.txt
	bash tools/setup_env.sh
	@touch $@

lock:
	LOCK=0 bash tools/setup_env.sh
	$(PY) tools/lock_requirements.py --output requirements-lock.txt --ros-output requirements-ros2-lock.txt
	@touch $(STAMP)

test: test-fast
	$(PY) -m pytest -q tests -m slow $(PYTEST_ARGS)

test-fast: install
	$(PY) -m pytest -q tests -m "not slow" -n $(TEST_WORKERS) $(PYTEST_ARGS)

# ruff (pyflakes and import order, ruff.toml) over the packages, tools and tests.
lint: install
	$(VENV)/bin/ruff check detic_memory embodied_bench tools tests

demo: install
	$(PY) tools/demo.py

clean:
	rm -rf output build *.egg-info
