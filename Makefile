# `make demo`: set everything up and run the short CAI demo; `make test`: set up and run the tests.
# Each target creates the virtual environment on first use.
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl

.PHONY: setup demo test lint benchmarks clean

$(VENV)/.installed: pyproject.toml
	bash scripts/setup_system.sh
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -e ".[dev]"
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(PY) examples/cai_demo.py --output-dir runs/demo

test: setup
	$(VENV)/bin/pytest -q

lint: setup
	$(VENV)/bin/ruff check torchrl_oc tests examples benchmarks scripts
	$(VENV)/bin/ruff format --check torchrl_oc tests examples benchmarks scripts

clean:
	rm -rf $(VENV) runs .pytest_cache
