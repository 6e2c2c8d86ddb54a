# Two commands for a new user: `make demo` and `make test`. Both install what is missing first.
# `make test-fast` runs the tests not marked slow (trainings, end-to-end tool runs, fresh processes, whole R50 and
# Detic models). Without CUDA the tests
# marked cuda are deselected (tests/conftest.py); `bash tools/check_device.sh` runs them on a machine with a GPU.
VENV ?= .venv
PY := $(VENV)/bin/python
export VENV
STAMP := $(VENV)/.detic_memory_setup
PYTEST_ARGS ?=

.PHONY: install test test-fast lint demo clean

install: $(STAMP)

$(STAMP): tools/setup_env.sh tools/install_detectron2.py setup.py requirements.txt requirements-test.txt requirements-detic.txt \
		requirements-ros2.txt
	bash tools/setup_env.sh
	@touch $@

test: install
	$(PY) -m pytest -q tests $(PYTEST_ARGS)

test-fast: install
	$(PY) -m pytest -q tests -m "not slow" $(PYTEST_ARGS)

# ruff (pyflakes and import order, ruff.toml) over the packages, tools and tests.
lint: install
	$(VENV)/bin/ruff check detic_memory embodied_bench tools tests

demo: install
	$(PY) tools/demo.py

clean:
	rm -rf output build *.egg-info
