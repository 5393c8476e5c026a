# Two commands for a fresh machine: `make sim` (a simulated race) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: sim demo test test-fast test-install lint bench clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PY) -m venv $(VENV)
	# torch first and pinned: this is the CPU wheel; an unpinned torch pulls a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

# A race flown by UDS: learned perception + switcher on the lock-step simulator, `paper` course and noise.
sim: $(STAMP)
	$(BIN)/uds sim --planner uds --transport lockstep --track paper --noise paper --json

# The simulator's MAVSDK demo: the fake PX4 flown over real UDP by a scripted pilot that knows the gates.
demo: $(STAMP)
	$(BIN)/uds sim --planner scripted --transport mavlink --track paper --json

# The whole suite in two passes: the CPU-bound tests on two workers, then the real-time flights over MAVLink
# (the `e2e` marker), which mostly wait on the clock, on four.
test: $(STAMP)
	$(BIN)/python -m pytest -m "not e2e and not install" -n 2 --dist worksteal
	$(BIN)/python -m pytest -m e2e -n 4 --dist worksteal

# The lean install from the package registry into a fresh venv (needs the network; CI runs it after the suite).
test-install: $(STAMP)
	$(BIN)/python -m pytest -m install

# The edit loop: the unit and property tests (neither `e2e` nor `slow`), under a minute.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not e2e and not slow and not install" -n 2 --dist worksteal

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/uds bench sim

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis .mypy_cache .import_linter_cache .grimp_cache
