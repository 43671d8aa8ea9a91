# ccalib — two commands: `make run` and `make test` (and `make docs`, the documentation site).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# torch first (this machine's CPU wheel); another build: `make TORCH_SPEC=... TORCH_INDEX="--index-url URL"`
# with URL the PyTorch wheel index of that build (see PyTorch's install instructions)
TORCH_SPEC  ?= torch==2.13.0
TORCH_INDEX ?=
SPEC ?= experiments/quickstart.yaml
# pinned versions of every dependency (pip constraints); `make install LOCK=` resolves the
# pyproject ranges afresh instead (e.g. with another TORCH_SPEC version)
LOCK ?= requirements.lock
CONSTRAINTS := $(if $(LOCK),-c $(LOCK))
STAMP := $(VENV)/.installed

.PHONY: run test test-slow test-all lint format typecheck bench docs install clean

install: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(CONSTRAINTS) $(TORCH_INDEX) "$(TORCH_SPEC)"
	$(BIN)/pip install --quiet $(CONSTRAINTS) -e ".[dev,docs]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/ccalib run $(SPEC)

# the suite in TEST_WORKERS processes (pytest-xdist; 0: in this one), an integration module's
# tests together on one worker (tests/conftest.py); the 30 slowest tests' times follow the
# results (where a slow CI run spent its time)
TEST_WORKERS ?= 2
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations=30

# the `slow` tests alone (a two-node Ray cluster, a chunked run): CI runs them after `make test`
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q --durations=30 -m slow

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m ""

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

typecheck: $(STAMP)
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m benchmarks

# the site from mkdocs.yml into site/ (git-ignored); --strict: a broken link or anchor, or a
# page missing from the nav, fails the build
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

clean:
	rm -rf $(VENV) ccalib-workspace .pytest_cache site
