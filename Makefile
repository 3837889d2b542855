# hetslam: `make demo` sets up and runs the simulator demo; `make test` sets up and runs every test.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TESTS ?= tests

.PHONY: setup system-packages demo test test-fast bench clean wheel-check

# The Debian packages outside the venv (PoCL's linker, python3-venv; pocl-opencl-icd warns), one line
# each, before anything is installed; a missing one stops here with the apt-get line (README).
system-packages:
	@PYTHON=$(PYTHON) .ci/system-packages.sh check

$(STAMP): pyproject.toml
	@PYTHON=$(PYTHON) .ci/system-packages.sh check
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,services,dev,viewer,ros]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(BIN)/hetslam demo

# HETSLAM_REQUIRE=data,opencl,zenoh (set by .ci/run) turns the skips for missing data, OpenCL or Zenoh
# into failures; pytest's exit 5 (no test collected) fails as every non-zero status does.
test: $(STAMP)
	@$(BIN)/python -m pytest -q -rs --durations=30 $(TESTS); rc=$$?; \
	[ $$rc != 5 ] || echo "make test: pytest collected no tests (exit 5): that is a failure"; exit $$rc

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -rs -m "not slow" tests

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_tracking.py
	$(BIN)/hetslam bench accel

clean:
	rm -rf out .pytest_cache

# The wheel as a user installs it: built, installed without extras into a fresh venv outside the
# checkout, `hetslam demo` and `hetslam run` (40 KITTI frames) from there, and a service command that
# names the missing extra (.ci/wheel-check.sh; needs the package index and the KITTI subset).
wheel-check:
	@PYTHON=$(PYTHON) .ci/wheel-check.sh

# hetslam deployed with docker compose on a real engine (installs and starts one if none runs); docs/deploy.md
.PHONY: system-test
system-test: $(STAMP)
	PYTHON=$(BIN)/python docker/system-test.sh
