# The README's two commands: `make compare` (the main job) and `make test` (the test suite).
# Each creates .venv on first use and installs the project into it.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: test test-all compare lint mutate clean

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

# Mutation testing (docs/testing.md): every function of ocp/, rhao/ and compare/ against the unit-level tests
# of [tool.mutmut] in pyproject.toml; one child process, niced, since it runs for hours.  MODULES='ocp.evaluate.*'
# restricts it to the mutants of one module (any mutmut name glob); `mutmut results` lists the survivors.
MODULES ?=
mutate: $(BIN)/.installed
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	nice -n 10 $(BIN)/mutmut run --max-children 1 $(MODULES)
	$(BIN)/mutmut export-cicd-stats

compare: $(BIN)/.installed
	$(BIN)/compare --horizon 60 --jobs 2

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache mutants
