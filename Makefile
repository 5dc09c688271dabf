# The two commands a newcomer needs: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# The scenario `make run` shows first in the live scene (paper Table II, row 1).
SCENARIO ?= square-prism-offset-low-friction
# pytest processes for `make test`, each taking whole test files (their servers and
# browsers are module-scoped; the browser files go to one process, see tests/conftest.py):
# the suite waits on servers and pages about as much as it computes, so two run it in
# 0.73x the time of one on a 2-core machine.
TEST_WORKERS ?= 2

.PHONY: run test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/prepush serve --scenario $(SCENARIO)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --no-loadscope-reorder

lint: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_check.py
	$(BIN)/prepush bench

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
