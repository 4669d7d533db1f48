# Two commands on a fresh machine: `make demo` (the main job) and `make test` (all tests).
# Each creates its own virtual environment in .venv first.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# e.g. make demo DEMO_ARGS='--duration 60 --speed 50'
DEMO_ARGS ?=
# test processes (pytest-xdist); a file's tests stay in one process. make test TEST_WORKERS=0 runs serially
TEST_WORKERS ?= 3
BENCH_OUT ?= runs/bench.json

.PHONY: demo test test-fast check bench venv clean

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

# Python writes its bytecode caches (__pycache__/, ignored by git) during the tests even where
# PYTHONDONTWRITEBYTECODE is set: the suite starts hundreds of vmcbraid processes, and each would
# compile the package's sources again (and each pytest worker rewrite every test file again)
TEST_ENV := PYTHONDONTWRITEBYTECODE=

# all tests, after the static checks (the CI command); the 15 slowest are listed at the end
test: check
	scripts/ensure-chromium
	$(TEST_ENV) $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=15

# the edit loop's quick check: the tests not marked slow (no browser, no whole scenario runs)
test-fast: $(VENV)/.installed
	$(TEST_ENV) $(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder -m "not slow" -q --durations=5

# every benchmark in a bounded form (<= 10 min), their figures into one file: make bench BENCH_OUT=runs/bench.json
bench: $(VENV)/.installed
	$(BIN)/python benchmarks/all.py --out $(BENCH_OUT)

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis .mypy_cache .ruff_cache
