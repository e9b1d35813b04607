# Two-command quick start: `make demo` (train the CPU preset, evaluate, write videos and curves) and
# `make test` (the CPU test suite CI runs). Each creates .venv when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ".[dev]"

venv: $(BIN)/python

demo: $(BIN)/python
	$(BIN)/python -m mjx_gap.train.demo

# the suite is dominated by XLA compilation, one test file per worker (pytest-xdist; -n auto = one per CPU core)
test: $(BIN)/python
	$(BIN)/python -m pytest -n auto --dist loadfile --durations=20 tests

lint: $(BIN)/python
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

crosscheck: $(BIN)/python
	$(BIN)/python -m mjx_gap.tools.crosscheck --poses 10000

.PHONY: venv demo test lint crosscheck
