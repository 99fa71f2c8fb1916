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
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev,sim,ik]"
	touch $@

install: $(BIN)/.installed

run: $(BIN)/.installed
	$(BIN)/lyapunov-policy reproduce hallway --outdir $(OUT)

# The Meca500 shelf experiment (about 30 min on 2 cores); the MSE box plot includes the 2D scenes
# whose results exist (make run, and `lyapunov-policy reproduce cross --outdir results/cross`).
shelf: $(BIN)/.installed
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/lyapunov-policy reproduce shelf --outdir results/shelf \
		--mse-from $(wildcard results/hallway results/cross)

lint: $(BIN)/.installed
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/ruff format --check src tests benchmarks examples
	$(BIN)/mypy src/lyapunov_policy

test: lint
	$(BIN)/python -m pytest -q

# API reference from the docstrings (pdoc) -> docs/api/ (not committed).
docs: $(BIN)/.installed
	$(BIN)/pdoc -o docs/api lyapunov_policy lyapunov_policy.scene lyapunov_policy.demos \
		lyapunov_policy.learning lyapunov_policy.avoidance lyapunov_policy.evaluation \
		lyapunov_policy.guarantees lyapunov_policy.arm lyapunov_policy.deploy \
		lyapunov_policy.control lyapunov_policy.plotting lyapunov_policy.experiments

# Performance checks (minutes; run on a quiet machine, results go to BENCHMARKS.md).
bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench_geometry.py
	$(BIN)/python benchmarks/bench_trajopt.py
	$(BIN)/python benchmarks/bench_training.py
	$(BIN)/python benchmarks/bench_inference.py
	$(BIN)/python benchmarks/bench_policy.py
	$(BIN)/python benchmarks/bench_arm_trajopt.py
	$(BIN)/python benchmarks/bench_certify.py

.PHONY: install run shelf lint test bench docs
