# All set-up happens here: `make test` and `make demo` work on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch lies on disk on our machines; installing it first keeps
# pip from pulling the multi-GB CUDA build to satisfy `torch>=2.2`.
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install lint test test-portable test-all demo bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)" || echo "note: $(TORCH_SPEC) not available here; pip resolves torch>=2.2 itself"
	$(PY) -m pip install -q -e ".[dev,geo,fast]"
	touch $(STAMP)

install: $(STAMP)

# Lint is part of the test: ruff (rules in pyproject.toml), import-linter's layers contract
# (imports point down the data flow) and mypy on the library packages.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy

# The portability check, then the whole suite: one pytest-xdist worker per core, each with one BLAS
# thread (two per worker oversubscribe the 2 cores: 365 s against 223 s measured); the 15 slowest
# tests are printed so that their cost stays visible.
PYTEST_PARALLEL := -n auto --dist worksteal --durations=15
test: lint test-portable
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q $(PYTEST_PARALLEL)

# The tests that compare two arithmetic paths, rerun on 2 BLAS and torch threads with every chunk size
# of the library forced small (tests/conftest.py): an exactness that holds only by one CPU's rounding
# fails here on any machine. docs/architecture.md lists what is bit-identical and what is not.
test-portable: $(STAMP)
	OMP_NUM_THREADS=2 OPENBLAS_NUM_THREADS=2 MKL_NUM_THREADS=2 AUVGP_TEST_PORTABILITY=1 \
		$(PY) -m pytest -q -p no:xdist -m "portability and not slow" --durations=5

test-all: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 $(PY) -m pytest -q -m "" $(PYTEST_PARALLEL)

demo: $(STAMP)
	$(VENV)/bin/auvgp demo

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out .pytest_cache
