# fear_ros: the commands a newcomer needs. Every target brings .venv up to date first
# (scripts/bootstrap_venv.sh: a no-op when requirements.txt and setup.py are unchanged).
#
#   make test       lint (ruff, import contract) + the whole test suite (what CI runs)
#   make test-fast  lint + every test not marked slow (multi-process ROS, launcher, learning runs): < 2 min
#   make run        the Adventure Seeker pipeline as ROS 2 nodes (env_node, fear_node, agent_node)
#   make train      the same experiment with the in-process reference trainer
#   make bench      the paper's experiments, writing BENCHMARKS.md numbers and plots

VENV   ?= .venv
PYTHON ?= python3
CONFIG ?= config/adventure_seeker.yaml
# Test processes (pytest-xdist), each on its own ROS domain (tests/conftest.py); 0: none, pytest runs them itself.
TEST_WORKERS ?= 2
BIN    := $(VENV)/bin
# Folders that may not exist yet in a fresh clone (git keeps no empty folders).
SOURCES := $(wildcard fear_ros msg_adapters tests bench launch setup.py)

.PHONY: help venv run train test test-fast lint format bench docs clean distclean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/'

venv:  ## create or update .venv from requirements.txt (idempotent)
	@VENV="$(VENV)" PYTHON="$(PYTHON)" bash scripts/bootstrap_venv.sh

run: venv  ## start env_node, fear_node and agent_node on CONFIG
	$(BIN)/fear-ros launch $(CONFIG)

train: venv  ## train on CONFIG in one process, without ROS
	$(BIN)/python -m fear_ros.train --config $(CONFIG)

test: lint  ## lint, format check, import contract, then every test (TEST_WORKERS processes, 2 by default)
	$(BIN)/pytest -q -n $(TEST_WORKERS) --dist worksteal --durations=25

test-fast: lint  ## lint, then the tests not marked slow (the edit loop; CI runs `test`)
	$(BIN)/pytest -q -m "not slow"

lint: venv  ## ruff lint and format check, import contract (.importlinter); changes nothing
	$(BIN)/ruff check $(SOURCES)
	$(BIN)/ruff format --check $(SOURCES)
	$(BIN)/lint-imports --no-logo --no-cache

format: venv  ## apply ruff's formatting and safe fixes
	$(BIN)/ruff format $(SOURCES)
	$(BIN)/ruff check --fix $(SOURCES)

bench: venv  ## reproduce the paper's experiments (long)
	$(BIN)/python bench/learning.py

docs: venv  ## regenerate the parameter tables in docs/parameters.md from fear_ros/config
	$(BIN)/python -m fear_ros.config.reference

clean:  ## remove build outputs and caches (keeps .venv and runs/)
	rm -rf build install log .pytest_cache .ruff_cache *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean  ## also remove .venv
	rm -rf $(VENV)
