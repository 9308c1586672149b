# The README's two commands: `make compare` (the main job) and `make test` (the test suite).
# Each creates .venv on first use and installs the project into it.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: test test-all compare lint clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

test: $(BIN)/.installed
	$(BIN)/python -m pytest

test-all: $(BIN)/.installed
	$(BIN)/python -m pytest -m ''

lint: $(BIN)/.installed
	$(BIN)/ruff check ocp rhao compare tests

compare: $(BIN)/.installed
	$(BIN)/compare --horizon 60 --jobs 2

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
