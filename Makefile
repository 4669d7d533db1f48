# Two commands on a fresh machine: `make demo` (the main job) and `make test` (all tests).
# Each creates its own virtual environment in .venv first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# e.g. make demo DEMO_ARGS='--duration 60 --speed 50'
DEMO_ARGS ?=
# test processes (pytest-xdist); a file's tests stay in one process. make test TEST_WORKERS=0 runs serially
TEST_WORKERS ?= 3

.PHONY: demo test check bench venv clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@

venv: $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/vmcbraid demo $(DEMO_ARGS)

# the static checks, before the tests: lint, format and types (mypy keeps its cache in .mypy_cache)
check: $(VENV)/.installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy

test: check
	scripts/ensure-chromium
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/solver.py

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .mypy_cache .ruff_cache
