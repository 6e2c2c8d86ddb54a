# Two commands for a new user: `make demo` and `make test`. Both install what is missing first.
VENV ?= .venv
PY := $(VENV)/bin/python
export VENV
STAMP := $(VENV)/.detic_memory_setup
PYTEST_ARGS ?=

.PHONY: install test demo clean

install: $(STAMP)

$(STAMP): tools/setup_env.sh tools/install_detectron2.py setup.py requirements.txt requirements-test.txt requirements-detic.txt
	bash tools/setup_env.sh
	@touch $@

test: install
	$(PY) -m pytest -q tests $(PYTEST_ARGS)

demo: install
	$(PY) tools/demo.py

clean:
	rm -rf output build *.egg-info
