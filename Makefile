# make run  - set up .venv if needed, then run the thesis experiment against the virtual rig
# make test - set up .venv if needed, then lint and run the whole test suite
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test lint format setup clean bench

setup: $(STAMP)

$(STAMP): pyproject.toml $(wildcard tests/plugins/*/pyproject.toml)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[dev]"
	for p in tests/plugins/*/; do if [ -f "$$p/pyproject.toml" ]; then $(PY) -m pip install --quiet -e "$$p" || exit 1; fi; done
	touch $(STAMP)

# The virtual rig's sensors are seeded off the thesis's nominal constants (DESIGN.md section 5), so
# `make run` calibrates the AD channels once (scripted operator, in-process rig of the same seed,
# cached in runs/) and runs the experiment with that calibration; without one, `rig run` uses
# Appendix D's nominal constants. RUN_ARGS adds options, e.g. make run RUN_ARGS="--rate 1000".
RUN_CAL  := runs/calibration-virtual-seed1.toml
RUN_ARGS ?=

run: $(STAMP)
	@test -f $(RUN_CAL) || $(VENV)/bin/rig calibrate --backend sim --seed 1 \
		--signals q1,q2,q1_dot,q2_dot,F1 --out $(RUN_CAL) \
		|| echo "calibration failed: running with the nominal constants"
	$(VENV)/bin/rig run $$(test -f $(RUN_CAL) && echo --calibration $(RUN_CAL)) $(RUN_ARGS)

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m pytest

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

bench: $(STAMP)
	$(VENV)/bin/rig bench

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
