# The two commands of the README. Both install what is missing first (scripts/bootstrap.sh).
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test test-fast lint setup

setup:
	@scripts/bootstrap.sh $(VENV)

## The main job on the embedded PostGIS: a synthetic city through ingest, cells, indexes, evaluation.
demo: setup
	$(BIN)/geolocate demo

## Run the test suite against a throwaway PostGIS that the tests start themselves: one
## process per core (at most 4; each starts its own PostGIS), the tests of a file together
## (they share what a module ingests once). `pytest tests/test_x.py` runs in one process.
test: setup
	$(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadfile

## While working: the same without the tests marked `slow` (the long end-to-end runs; each
## file keeps its quickest test, but for the demo, server-gone and browser ones). CI runs
## `make test`.
test-fast: setup
	$(BIN)/python -m pytest -n auto --maxprocesses 4 --dist loadfile -m "not slow"

## Lint, format check and type check.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
