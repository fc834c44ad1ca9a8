# skyharvest: set-up, main job, tests, benchmarks. Every target is idempotent.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TORCH   := torch==2.13.0

.PHONY: setup demo test mutate bench bench-learn bench-agents bench-sweep bench-all clean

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

# Mutation testing ([tool.mutmut] in pyproject.toml); hours of CPU for every module: MUTANTS="glob ..." picks
# mutants by name (e.g. MUTANTS="skyharvest.vector_env*"), results in mutants/ (`mutmut results`).
MUTANTS ?=
mutate: setup
	$(BIN)/python -c "import mutmut" 2>/dev/null || $(BIN)/python -m pip install --quiet "mutmut>=3.8,<4"
	env -u PYTHONPATH nice -n 10 $(BIN)/mutmut run --max-children 2 $(MUTANTS)
	$(BIN)/mutmut export-cicd-stats 2>/dev/null || true

bench: setup          # core model: world, DP, env, LoS, scaling (~2 min)
	$(BIN)/python benchmarks/run_all.py

bench-learn: setup    # channel learning and localization, 10 seeds (~5 min)
	$(BIN)/python benchmarks/bench_localization.py

bench-agents: setup   # real episodes to 95 %, 10 seeds (~25 min), and our DQN vs Stable-Baselines3 (~10 min)
	$(BIN)/python benchmarks/sample_efficiency.py
	$(BIN)/python benchmarks/bench_dqn_sb3.py

bench-sweep: setup    # 1 vs 2 local workers (~3 min)
	$(BIN)/python benchmarks/sweep_speedup.py

bench-all: bench bench-learn bench-agents bench-sweep

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info mutants
