# The two commands of the README. Both install what is missing first (scripts/bootstrap.sh).
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: demo test lint setup

setup:
	@scripts/bootstrap.sh $(VENV)

## The main job on the embedded PostGIS: a synthetic city through ingest, cells, indexes, evaluation.
demo: setup
	$(BIN)/geolocate demo

## Run the test suite against a throwaway PostGIS that the tests start themselves.
test: setup
	$(BIN)/python -m pytest

## Lint, format check and type check.
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy
