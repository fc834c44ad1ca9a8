# skyharvest: set-up, main job, tests, benchmarks. Every target is idempotent.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TORCH   := torch==2.13.0

.PHONY: setup demo test bench bench-learn bench-agents bench-map bench-sweep bench-all clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e ".[dev,ray,tensorboard]" $(TORCH)
	touch $(STAMP)

demo: setup
	$(BIN)/skyharvest reproduce --quick --out results/demo

test: setup
	$(BIN)/python -m pytest -q

bench: setup          # core model: world, DP, env, LoS, scaling (~2 min)
	$(BIN)/python benchmarks/run_all.py

bench-learn: setup    # channel learning and localization, 10 seeds (~5 min)
	$(BIN)/python benchmarks/bench_localization.py

bench-agents: setup   # real episodes to 95 %, 10 seeds (~25 min), and our DQN vs Stable-Baselines3 (~10 min)
	$(BIN)/python benchmarks/sample_efficiency.py
	$(BIN)/python benchmarks/bench_dqn_sb3.py

bench-map: setup      # map-based DQN vs standard DQN (10 seeds each), its speed, memory and ablation (long; --from DIR reuses a reproduce run)
	$(BIN)/python benchmarks/bench_map_dqn.py $(BENCH_MAP_ARGS)

bench-sweep: setup    # 1 vs 2 local workers (~3 min)
	$(BIN)/python benchmarks/sweep_speedup.py

bench-all: bench bench-learn bench-agents bench-map bench-sweep

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
