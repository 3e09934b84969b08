# The targets people type. Each one sets up what it needs: a venv in .venv, the Python packages
# and the Rust extension (maturin develop --release). `make run` installs only the main job's
# packages (requirements-run.txt); `make test` everything the tests use (requirements-dev.txt,
# which includes them); `make bench` the speed peers too (requirements-bench.txt).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
# --no-compile: Python writes the bytecode of what it imports anyway; compiling every file of
# numpy, scipy and matplotlib up front costs `make run` more CPU than the main job itself.
PIP    := $(BIN)/python -m pip install --quiet --disable-pip-version-check --no-compile
# ... which it does not where PYTHONDONTWRITEBYTECODE is set (some CI images and sandboxes
# set it): then every process compiles the sources of all it imports again (torch: 15 s of a
# 25 s `shoal-agents train`, measured), in each of the test suite's subprocesses. The bytecode
# goes into .venv and the checkout's __pycache__ folders (git ignores them).
unexport PYTHONDONTWRITEBYTECODE
SCENARIO ?= paper
OUT    ?= out/$(SCENARIO)

.PHONY: setup setup-run build build-run run test test-rust test-python lint fmt bench fuzz clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(VENV)/.run-deps: $(BIN)/python requirements-run.txt
	$(PIP) -r requirements-run.txt
	touch $@

$(VENV)/.deps: $(VENV)/.run-deps requirements-dev.txt agents/pyproject.toml
	$(PIP) --upgrade pip
	$(PIP) -r requirements-dev.txt
	$(PIP) --no-deps -e agents
	touch $@

$(VENV)/.bench-deps: $(VENV)/.run-deps requirements-bench.txt
	$(PIP) -r requirements-bench.txt
	touch $@

setup-run: $(VENV)/.run-deps   ## the main job's packages only

setup: $(VENV)/.deps           ## everything: tests, lint, shoal-agents

build-run: setup-run
	$(BIN)/maturin develop --release --quiet

build: setup
	$(BIN)/maturin develop --release --quiet

run: build-run                 ## the main job: the paper scenario end to end
	$(BIN)/shoal run $(SCENARIO) --out $(OUT)

test: lint test-rust test-python   ## every test

test-rust:
	cargo test -p shoal-core --release

test-python: build
	$(BIN)/python -m pytest

lint: build
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets --release -- -D warnings
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy.stubtest shoal._core

fmt: setup
	cargo fmt --all
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: build $(VENV)/.bench-deps   ## speed (one table of ratios) and control quality
	$(BIN)/python benchmarks/bench.py --write-results
	$(BIN)/python benchmarks/bench_control.py --write-results

FUZZ_SECONDS ?= 600
FUZZ_DIR ?= out/fuzz
fuzz: build                    ## scenario, binding and pickle fuzzers (seed corpus fuzz/corpus; writes to FUZZ_DIR)
	$(BIN)/python fuzz/fuzz.py --seconds $(FUZZ_SECONDS) --target all --dir $(FUZZ_DIR)

clean:
	rm -rf $(VENV) target out
