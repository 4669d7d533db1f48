# Two commands on a fresh machine: `make demo` (the main job) and `make test` (all tests).
# Each creates its own virtual environment in .venv first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# e.g. make demo DEMO_ARGS='--duration 60 --speed 50'
DEMO_ARGS ?=

.PHONY: demo test bench venv clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

venv: $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/vmcbraid demo $(DEMO_ARGS)

test: $(VENV)/.installed
	scripts/ensure-chromium
	$(BIN)/python -m pytest

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/solver.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis
