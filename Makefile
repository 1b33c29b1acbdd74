# The two commands of the README: `make demo` and `make test`. Both create .venv if missing.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: install demo test lint typecheck unit vcan clean

# pip takes torch==2.13.0 (CPU build) from the local wheel directory; see pyproject.toml.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The mission on generated pasture among 20 people, through every wire protocol, 2 minutes.
demo: $(STAMP)
	$(BIN)/swagbot bench --scenario mission --duration 120 --seed 0 \
		--set sim.crowd.max_agents_count=20 --report out/demo-report.json

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy

unit: $(STAMP)
	$(BIN)/pytest

# The SocketCAN tests (tests/vcan) in a small qemu VM: this kernel has no AF_CAN (docs/can.md).
vcan: $(STAMP)
	VENV=$(VENV) tools/vcan_vm/run.sh

test: lint typecheck unit vcan

clean:
	rm -rf $(VENV) out .mypy_cache .pytest_cache .ruff_cache
