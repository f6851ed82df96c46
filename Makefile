# The two commands a user types on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-stages test-unit test-slow test-wheel test-vcan bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The main job on the embedded default: tune the emulated drive from factory defaults.
demo: $(STAMP)
	$(BIN)/servotune demo

# The whole suite, in stages: each test is in exactly one (checked first); the unit tests
# (`pytest` alone, at most 4 minutes), the tests marked slow (plant grids, whole sessions), the
# installed wheel, then the SocketCAN tests inside a VM.
test: test-stages test-unit test-slow test-wheel test-vcan

test-stages: $(STAMP)
	SERVOTUNE_PYTHON=$(CURDIR)/$(BIN)/python bash .ci/stages.sh check

test-unit: $(STAMP)
	bash .ci/install-mbpoll.sh
	SERVOTUNE_PYTHON=$(CURDIR)/$(BIN)/python bash .ci/stages.sh unit

test-slow: $(STAMP)
	bash .ci/install-mbpoll.sh
	bash .ci/install-chromium.sh
	SERVOTUNE_PYTHON=$(CURDIR)/$(BIN)/python bash .ci/stages.sh slow

# Builds the wheel, installs it (not editable) into a fresh venv and runs every subcommand.
test-wheel:
	SERVOTUNE_WHEEL_PYTHON=$(PYTHON) bash .ci/wheel-check.sh

# Boots a real Linux kernel (qemu, virtme-ng), brings vcan0 up, runs the tests marked `vcan`.
test-vcan: $(STAMP)
	bash .ci/vcan/run-vcan-tests.sh

bench: $(STAMP)
	$(BIN)/servotune bench

clean:
	rm -rf $(VENV) build *.egg-info
