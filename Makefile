# The README's two commands: `make compare` (the main job) and `make test` (the test suite).
# Each creates .venv on first use and installs the project into it.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin

.PHONY: test test-perturbed test-all compare lint mutate clean

# constraints.txt pins every package to the versions that wrote results/ (docs/testing.md)
$(BIN)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $@

test: $(BIN)/.installed
	$(BIN)/python -m pytest

# the suite with every closed loop run as replica r + 1 (perturbed by 1e-12): what CI runs after `make test`
test-perturbed: $(BIN)/.installed
	$(BIN)/python -m pytest --replica-offset 1

test-all: $(BIN)/.installed
	$(BIN)/python -m pytest -m ''

lint: $(BIN)/.installed
	$(BIN)/ruff check ocp rhao compare tests

# Mutation testing (docs/testing.md): every function of ocp/, rhao/ and compare/ against the unit-level tests
# of [tool.mutmut] in pyproject.toml; one child process, niced, since it runs for hours.  MODULES='ocp.evaluate.*'
# restricts it to the mutants of one module (any mutmut name glob); `mutmut results` lists the survivors.
MODULES ?=
mutate: $(BIN)/.installed
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev]'
	nice -n 10 $(BIN)/mutmut run --max-children 1 $(MODULES)
	$(BIN)/mutmut export-cicd-stats

compare: $(BIN)/.installed
	$(BIN)/compare --horizon 60 --jobs 2

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache mutants
