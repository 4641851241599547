# All set-up happens here: `make test` and `make demo` work on a fresh clone.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch lies on disk on our machines; installing it first keeps
# pip from pulling the multi-GB CUDA build to satisfy `torch>=2.2`.
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install lint test test-all demo bench clean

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

test: lint
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

demo: $(STAMP)
	$(VENV)/bin/auvgp demo

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) demo_out .pytest_cache
