# make run  - set up .venv if needed, then run the thesis experiment against the virtual rig
# make test - set up .venv if needed, then lint (ruff, the layer contract) and run the whole test suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test test-system lint format setup clean bench

setup: $(STAMP)

$(STAMP): pyproject.toml $(wildcard tests/plugins/*/pyproject.toml)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	for p in tests/plugins/*/; do if [ -f "$$p/pyproject.toml" ]; then $(PY) -m pip install --quiet -e "$$p" || exit 1; fi; done
	touch $(STAMP)

# The default virtual rig's sensors match Appendix D's constants, as the thesis's rig did (its
# constants were that rig's calibration), so `make run` is plain `rig run` with them. A rig to
# calibrate first: virtual_hw/rig_off_nominal.toml (README.md, "Run the experiment").
# RUN_ARGS adds options, e.g. make run RUN_ARGS="--rate 1000".
RUN_ARGS ?=

run: $(STAMP)
	$(VENV)/bin/rig run $(RUN_ARGS)

# the tests without real-time runs on two workers, then the real-time ones alone (a busy second
# CPU makes the hypervisor stall a 2-vCPU VM's real-time runs); tests/system: make test-system
test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -n 2 -m "not realtime and not system"
	$(PY) -m pytest -m "realtime and not system"

# the attack suite and the fault matrix (issue: command authority): about 4 minutes here
test-system: $(STAMP)
	$(PY) -m pytest -m system -s

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(VENV)/bin/lint-imports

format: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

bench: $(STAMP)
	$(VENV)/bin/rig bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
