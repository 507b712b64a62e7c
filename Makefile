# Two commands on a fresh machine: `make run` and `make test`. Both bootstrap what is missing.
VENV    ?= .venv
PY      := $(VENV)/bin/python
QAM     := $(VENV)/bin/qam
STAMP   := $(VENV)/.bootstrapped
JS      := tests/js/node_modules/.installed
MISSION ?= missions/inspect.yaml
PYTEST_ARGS ?=

.PHONY: all bootstrap run test bench clean-recordings

all: test

$(STAMP): pyproject.toml requirements.lock
	@bash scripts/bootstrap.sh "$(VENV)"
	@touch $@

$(JS): tests/js/package.json
	@cd tests/js && npm install --no-audit --no-fund --silent
	@touch $@

bootstrap: $(STAMP) $(JS)

run: bootstrap
	$(QAM) run $(MISSION)

test: bootstrap
	@bash scripts/test.sh $(PYTEST_ARGS)

bench: bootstrap
	$(PY) bench/codecs.py
	$(PY) bench/bus.py
	$(PY) bench/recorder.py --seconds 60
	$(PY) bench/sim.py --baseline 0ec05ce
	$(PY) bench/map_collision.py --baseline dbdd0b7
	$(PY) bench/mapping.py --run-mission
	$(PY) bench/detection.py
	$(PY) bench/registration.py
	$(PY) bench/summary.py

clean-recordings:
	rm -rf recordings/*-*/ recordings/latest
