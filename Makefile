# navida-data: `make shards` builds the default dataset, `make test` runs the suite.
# Two install stamps: `make shards` (and `schemas`, `smoke`) needs only the core dependencies;
# `make test`, `lint`, `bench` and `install` add the extras the suite exercises (torch, Ray, Rerun, ...).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TEST_EXTRAS := test,train,ray,viz,vlm
CORE_STAMP := $(VENV)/.installed-core
TEST_STAMP := $(VENV)/.installed-test

.PHONY: install shards test test-slow lint bench schemas smoke clean ablation

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(CORE_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	touch $@

$(TEST_STAMP): pyproject.toml $(CORE_STAMP)
	$(BIN)/pip install --quiet -e '.[$(TEST_EXTRAS)]'
	touch $@

install: $(TEST_STAMP)

shards: $(CORE_STAMP)
	$(BIN)/navida-data build pipelines/synthetic.toml --out shards

test: $(TEST_STAMP)
	$(BIN)/python -m pytest -n 2 -m "not slow" tests

test-slow: $(TEST_STAMP)
	$(BIN)/python -m pytest -n 2 -m slow tests

lint: $(TEST_STAMP)
	$(BIN)/pip install --quiet ruff mypy
	$(BIN)/ruff check navida_data tests benchmarks
	$(BIN)/mypy navida_data

schemas: $(CORE_STAMP)
	$(BIN)/navida-data schemas --out schemas

bench: $(TEST_STAMP)
	$(BIN)/python benchmarks/run.py

# the IDS ablation (docs/ablation.md, from the current code); builds pipelines/nav.toml into nav-shards if absent
ablation: $(TEST_STAMP)
	$(BIN)/python scripts/ablation.py

smoke: $(CORE_STAMP)
	bash ../shared/checks/smoke.sh

clean:
	rm -rf shards stats.png report .pytest_cache .hypothesis
