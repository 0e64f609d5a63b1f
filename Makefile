# One command sets up and runs the main job, one sets up and runs every test (README).
VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
SOURCES := $(shell find crates python examples -name '*.rs' -o -name '*.py' -o -name '*.toml' 2>/dev/null) pyproject.toml Cargo.toml

.PHONY: setup run test rust-test py-test lint bench

setup: $(VENV)/.installed

$(VENV)/.installed: $(SOURCES)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q -U pip
	$(VENV)/bin/pip install -q ".[test]"
	touch $@

run: setup
	$(VENV)/bin/deepweather run standard-wall --out out/standard-wall

lint:
	cargo fmt --all --check
	cargo clippy -p deepweather-core --all-targets -- -D warnings
	PYO3_PYTHON=$(abspath $(PY)) cargo clippy -p deepweather-py -- -D warnings

rust-test:
	cargo test --release -p deepweather-core

py-test: setup
	$(VENV)/bin/python -m pytest -q

test: setup lint rust-test py-test
