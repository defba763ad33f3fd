# Two commands a newcomer needs: `make demo` (the main job) and `make test`.
# Both create the virtual environment in .venv and install swingdamp into it first.
#
# The tests come in four tiers (tests/conftest.py says which test is in which; docs/architecture.md):
# `make test` runs them all; `make test-fast` is the unit tier alone (the inner loop); `make
# test-TIER` any one tier. The unit and lockstep tiers are CPU-bound and deterministic, so they
# run over $(WORKERS) pytest-xdist workers (a test file stays on one worker, its module fixtures
# once); the udp and external tiers are paced by the wall clock and run one test at a time.
# PYTEST_ARGS is passed on (e.g. PYTEST_ARGS=-x); a tier target with no test selected (pytest's
# exit code 5, e.g. PYTEST_ARGS=tests/test_plans.py for test-udp) is not a failure.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
WORKERS ?= 2
PYTEST_ARGS ?=
PYTEST := $(BIN)/python -m pytest -q $(PYTEST_ARGS)
PARALLEL := $(if $(filter-out 0 1,$(WORKERS)),-n $(WORKERS) --dist loadfile,)

.PHONY: demo test test-fast test-unit test-lockstep test-udp test-external bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/swingdamp demo

# Every tier: the CPU-bound two over the workers, then the wall-clock two one test at a time
# (two pytest runs, not four: each collects the whole suite first). Both run even after a
# failure; fails if either did.
test: $(VENV)/.installed
	@status=0; \
	$(PYTEST) -m "unit or lockstep" $(PARALLEL) || status=1; \
	$(PYTEST) -m "udp or external" || status=1; \
	exit $$status

test-fast: test-unit

test-unit: $(VENV)/.installed
	$(PYTEST) -m unit $(PARALLEL) || [ $$? -eq 5 ]

test-lockstep: $(VENV)/.installed
	$(PYTEST) -m lockstep $(PARALLEL) || [ $$? -eq 5 ]

test-udp: $(VENV)/.installed
	$(PYTEST) -m udp || [ $$? -eq 5 ]

test-external: $(VENV)/.installed
	$(PYTEST) -m external || [ $$? -eq 5 ]

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/plant_speed.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
