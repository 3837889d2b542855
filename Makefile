# hetslam: `make demo` sets up and runs the simulator demo; `make test` sets up and runs every test.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo test test-fast bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,services,dev]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/hetslam demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -rs tests

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -rs -m "not slow" tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_tracking.py
	$(BIN)/hetslam bench accel

clean:
	rm -rf out .pytest_cache

# hetslam deployed with docker compose on a real engine (installs and starts one if none runs); docs/deploy.md
.PHONY: system-test
system-test: $(STAMP)
	PYTHON=$(BIN)/python docker/system-test.sh
