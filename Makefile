# Quick start: `make demo` and `make test`; each creates .venv and installs the project first.
# `make test` includes tests/test_packaging.py: it builds the wheel, installs it into a throw-away
# venv and runs `jaxbal charpoly` and `jaxbal sweep` from outside the checkout.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: demo test test-all slow bench lint wheel clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m experiments.run_all --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -m 'slow or not slow'

bench: $(STAMP)
	$(BIN)/python -m pip install -e '.[bench]'
	$(BIN)/python benchmarks/throughput.py --json $(OUT)/bench_throughput.json
	$(BIN)/python benchmarks/contact_throughput.py --json $(OUT)/bench_contact.json
	$(BIN)/python benchmarks/scaling.py --json $(OUT)/bench_scaling.json
	$(BIN)/python benchmarks/trig_ab.py --json $(OUT)/bench_trig.json

wheel: $(STAMP)
	$(BIN)/python -m pip wheel --no-deps --no-build-isolation -w dist .

lint: $(STAMP)
	$(BIN)/ruff check jaxbal experiments tests benchmarks

clean:
	rm -rf $(OUT) .pytest_cache build dist
