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

# Every tier, at once: the wall-clock two (udp, external) one test at a time at normal priority,
# and beside them the CPU-bound two over the workers at the lowest priority there is (SCHED_IDLE,
# chrt; nice 19 without it), so that they take only the CPU the paced tests leave and never
# delay a tick of theirs (measured: the udp tier takes about the same time as alone, and the
# two end within a minute of each other). Their output is kept and printed when both are done (Ctrl-C stops both). Both always
# run to the end; fails if either did.
# The plant's numba kernels compiled into their cache once, before the tiers start: on a fresh
# checkout every process that flies the plant would otherwise compile them at once (3.5 s of CPU
# each here, and a plant subprocess seconds late to its first tick); 1 s when the cache is warm.
WARM := $(BIN)/python -c "from swingdamp.sim.params import Scenario; from swingdamp.sim.plant import Plant; Plant(Scenario()).warm_up()"
IDLE := $(shell command -v chrt >/dev/null 2>&1 && chrt --idle 0 true 2>/dev/null && echo "chrt --idle 0" || echo "nice -n 19")
test: $(VENV)/.installed
	@$(WARM)
	@status=0; out=$$(mktemp); \
	echo "make test: the unit and lockstep tiers run beside the udp and external tiers, at idle priority; their output follows these"; \
	$(IDLE) $(PYTEST) -m "unit or lockstep" $(PARALLEL) > $$out 2>&1 & cpu=$$!; \
	trap 'kill $$cpu 2>/dev/null; rm -f $$out' INT TERM; \
	$(PYTEST) -m "udp or external" || status=1; \
	wait $$cpu || status=1; \
	echo "--- the unit and lockstep tiers:"; cat $$out; rm -f $$out; \
	exit $$status

test-fast: test-unit

test-unit: $(VENV)/.installed
	$(PYTEST) -m unit $(PARALLEL) || [ $$? -eq 5 ]

test-lockstep: $(VENV)/.installed
	@$(WARM)
	$(PYTEST) -m lockstep $(PARALLEL) || [ $$? -eq 5 ]

test-udp: $(VENV)/.installed
	@$(WARM)
	$(PYTEST) -m udp || [ $$? -eq 5 ]

test-external: $(VENV)/.installed
	$(PYTEST) -m external || [ $$? -eq 5 ]

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/plant_speed.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
