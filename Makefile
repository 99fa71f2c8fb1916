# Two commands set everything up on a fresh machine:
#   make run   - create .venv, install, run the hallway experiment end to end (results/hallway)
#   make test  - create .venv, install with dev tools, lint, type-check and run the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= results/hallway

$(BIN)/.installed: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev,sim]"
	touch $@

install: $(BIN)/.installed

run: $(BIN)/.installed
	$(BIN)/lyapunov-policy reproduce hallway -o $(OUT)

# The Meca500 shelf experiment (about 30 min on 2 cores); the MSE box plot includes the 2D scenes
# whose results exist (make run, and `lyapunov-policy reproduce cross -o results/cross`).
shelf: $(BIN)/.installed
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/lyapunov-policy reproduce shelf -o results/shelf \
		--mse-from $(wildcard results/hallway results/cross)

lint: $(BIN)/.installed
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/mypy src/lyapunov_policy

test: lint
	$(BIN)/python -m pytest -q

# Performance checks (minutes; run on a quiet machine, results go to BENCHMARKS.md).
bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench_geometry.py
	$(BIN)/python benchmarks/bench_trajopt.py
	$(BIN)/python benchmarks/bench_training.py
	$(BIN)/python benchmarks/bench_inference.py
	$(BIN)/python benchmarks/bench_policy.py
	$(BIN)/python benchmarks/bench_arm_trajopt.py
	$(BIN)/python benchmarks/bench_certify.py

.PHONY: install run shelf lint test bench
