# CDMSense: `make run` starts the daemon on the digital twin; `make test` checks everything.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
# `make run` options: HOST, PORT, RIG, CAMERA on the command line (make run PORT=8100), or the
# daemon's own CDMSENSE_HOST, CDMSENSE_PORT, CDMSENSE_RIG, CDMSENSE_CAMERA from the environment
# (the first wins when both are given). Every other CDMSENSE_* (TOKEN, DATA_DIR, ...) reaches the
# daemon as it is. Unset: 127.0.0.1, 8000, the twin, the twin's camera.
HOST   ?= $(or $(CDMSENSE_HOST),127.0.0.1)
PORT   ?= $(or $(CDMSENSE_PORT),8000)
RIG    ?= $(or $(CDMSENSE_RIG),sim)
CAMERA ?= $(or $(CDMSENSE_CAMERA),sim)

PIP_VERSION ?= 26.3.1
RUN_LOCK := requirements/run.lock
DEV_LOCK := requirements/dev.lock

.DEFAULT_GOAL := help
.PHONY: help run test lint typecheck pytest fast bench model soak clean docs-plots lock

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q pip==$(PIP_VERSION)

# Installs come from the lock files (every package pinned, with its hashes), then the package
# itself without its dependencies, built by the locked setuptools. Stamps make them
# incremental: pip only runs again when a lock file or pyproject.toml changes.
$(VENV)/.run-installed: pyproject.toml $(RUN_LOCK) | $(BIN)/python
	$(BIN)/pip install -q --require-hashes -r $(RUN_LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	@touch $@

$(VENV)/.dev-installed: pyproject.toml $(DEV_LOCK) | $(BIN)/python
	$(BIN)/pip install -q --require-hashes -r $(DEV_LOCK)
	$(BIN)/pip install -q --no-deps --no-build-isolation -e .
	@touch $@ $(VENV)/.run-installed

lock: $(VENV)/.dev-installed ## refresh requirements/*.lock from pyproject.toml (after editing its dependencies)
	$(BIN)/python scripts/lock.py

run: $(VENV)/.run-installed ## start the daemon on the twin (PORT=, HOST=, RIG=, CAMERA= or CDMSENSE_*)
	$(BIN)/cdmsense serve --rig $(RIG) --camera $(CAMERA) --host $(HOST) --port $(PORT)

test: $(VENV)/.dev-installed lint typecheck pytest ## install dev+train extras, lint, type-check, run every test

lint: $(VENV)/.dev-installed ## ruff, import layers, hadolint
	$(BIN)/ruff check daemon tests bench scripts
	$(BIN)/lint-imports
	$(BIN)/hadolint Dockerfile

typecheck: $(VENV)/.dev-installed ## mypy --strict on the package
	$(BIN)/mypy

# Most tests wait on real time (twin sample rates, settle times, daemons starting), so the bulk
# runs on PYTEST_WORKERS xdist processes, a test file to a worker (a module's daemon or browser
# starts once); the `serial` tests (wall-clock bounds, rates, firmware on simavr) run after it,
# alone, as they are timed. Both stages run even when the first fails; then
# scripts/check_test_split.py checks that together they ran every collected test exactly once.
# Each stage prints its slowest tests, so a CI log says where the suite's ~10 minutes go.
PYTEST_WORKERS ?= 2
PYTEST_DURATIONS ?= 12
SPLIT_DIR := .pytest-split

# Bytecode is cached even where PYTHONDONTWRITEBYTECODE is set in the environment: without it,
# every process compiles the package from source again (each daemon and CLI run the suite
# starts: ~0.3 s of CPU each) and pytest rewrites every test module's asserts again in each
# stage (the serial stage's collection: ~13 s cold, ~5 s cached). The caches are __pycache__
# directories, which git ignores.
pytest: export PYTHONDONTWRITEBYTECODE :=

pytest: $(VENV)/.dev-installed ## every test: the bulk on 2 workers, then the serial ones alone
	@rm -rf $(SPLIT_DIR)
	@status=0; \
	echo "== pytest, stage 1 of 2: -m 'not serial' on $(PYTEST_WORKERS) workers"; \
	CDMSENSE_TEST_SPLIT=$(SPLIT_DIR)/parallel $(BIN)/pytest -n $(PYTEST_WORKERS) --dist loadfile \
	  --durations=$(PYTEST_DURATIONS) -m "not serial" || status=$$?; \
	echo "== pytest, stage 2 of 2: -m serial, one process"; \
	CDMSENSE_TEST_SPLIT=$(SPLIT_DIR)/serial $(BIN)/pytest -p no:xdist \
	  --durations=$(PYTEST_DURATIONS) -m serial || status=$$?; \
	$(BIN)/python scripts/check_test_split.py $(SPLIT_DIR) || status=$$?; \
	exit $$status

fast: $(VENV)/.dev-installed ## the tests without the slow end-to-end ones
	$(BIN)/pytest -m "not slow"

bench: $(VENV)/.dev-installed ## run the benchmarks (each prints its table)
	$(BIN)/python bench/vision.py
	$(BIN)/python bench/inference.py
	$(BIN)/python bench/trials.py
	$(BIN)/python bench/stream.py --seconds 5

soak: $(VENV)/.dev-installed ## 10-minute soak: daemon at 200 Hz, 10 WS clients, campaigns back to back
	$(BIN)/python bench/soak.py --minutes 10

model: $(VENV)/.dev-installed ## rebuild the shipped models from a fresh twin campaign
	bash scripts/make_models.sh

docs-plots: $(VENV)/.dev-installed ## regenerate the figures under docs/img and the docs' tables
	$(BIN)/python scripts/plot_simulator.py
	$(BIN)/python scripts/arc_window.py
	$(BIN)/python scripts/docs_tables.py

clean: ## remove the virtual environment and caches
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis
