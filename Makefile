# kestrel: two commands from a fresh clone.
#   make demo   - create the virtual environment if missing, install, run a full simulation run
#   make test   - create it if missing, install with test extras, run `make lint` and the tests
#   make test-fast - the tests not marked slow, for local work
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
PIP     = $(PY) -m pip

.PHONY: demo test test-fast lint bench clean

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(VENV)/bin/python
	$(PIP) install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(VENV)/bin/python
	$(PIP) install --quiet -e '.[test]'
	touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(PY) -m harness.demo

# The guard rails (configured in pyproject.toml): ruff (style, complexity, parameter count,
# namespace packages, package docstrings, commented-out code), import-linter (the layers and no
# import cycles), vulture (dead code).
lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports --no-logo --no-cache
	$(VENV)/bin/vulture

test: lint
	$(PY) -m pytest -q

# local work: the tests not marked slow (CI runs everything with `make test`)
test-fast: $(VENV)/.installed-test
	$(PY) -m pytest -q -m "not slow"

bench: $(VENV)/.installed-test
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf logs/*/ .pytest_cache .ruff_cache .hypothesis build dist
