# beambots: `make verify` then `make test` on a fresh machine; nothing else to install.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-dev

.PHONY: venv verify generate test test-fast demo fleet-demo bench spec-diff clean

# The environment is (re)built when missing or when pyproject.toml changes.
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

venv: $(STAMP)

## verify: load + validate the spec, prove every obligation, score the mutants, fail on drift
verify: $(STAMP)
	$(BIN)/beambots verify

## generate: rewrite src/beambots/_generated/ from spec/safety.toml
generate: $(STAMP)
	$(BIN)/beambots generate

## test: the whole test suite
test: $(STAMP)
	$(BIN)/python -m pytest

## demo: the simulated robot, end to end
demo: $(STAMP)
	$(BIN)/beambots demo

## fleet-demo: Mosquitto and five simulated robot processes: arm, fleet e-stop, SIGKILL, release
fleet-demo: $(STAMP)
	$(BIN)/python -m beambots.fleet.demo

## bench: every benchmark under bench/ (figures and ratios; not tests)
bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

## spec-diff BASE=<rev>: what the working spec changes against BASE (default main)
BASE ?= main
spec-diff: $(STAMP)
	$(BIN)/beambots spec-diff $(BASE):spec/safety.toml spec/safety.toml

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info
