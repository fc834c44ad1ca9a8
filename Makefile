# skyharvest: set-up, main job, tests, benchmarks. Every target is idempotent.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TORCH   := torch==2.13.0
TEST_WORKERS ?= 2

.PHONY: setup llvm demo test mutation-sample bench bench-learn bench-agents bench-map bench-sweep bench-suite bench-generalize bench-in-flight bench-fleet bench-speed bench-scale bench-ray bench-raytraced study-raytraced bench-all clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory llvm
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e ".[dev,ray,tensorboard,raytracing]" $(TORCH)
	touch $(STAMP)

# Sionna RT's engine (Dr.Jit) needs the system's LLVM >= 19 (with Debian 12's LLVM 15 it aborts). Installed with
# apt-get where there is one (as root, or through sudo); elsewhere one line says what to install.
llvm:
	@if $(PY) src/skyharvest/_llvm.py >/dev/null 2>&1; then :; \
	elif command -v apt-get >/dev/null 2>&1; then \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q libllvm19 >/dev/null 2>&1 || \
	  { $$SUDO apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q libllvm19 >/dev/null; } || \
	  echo "skyharvest: could not install libllvm19: ray tracing needs LLVM >= 19 (set DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so)"; \
	else echo "skyharvest: ray tracing needs LLVM >= 19: install it (e.g. brew install llvm) and set DRJIT_LIBLLVM_PATH=/path/to/libLLVM.so"; fi

demo: setup
	$(BIN)/skyharvest reproduce --quick --out results/demo

test: setup             # the suite on TEST_WORKERS processes (pytest-xdist; one per core here), a file per worker
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile

# Mutation sample (tools/mutation_sample.py): 3 mutants drawn from every module (seeded), each run against the
# tests that execute its line (a coverage map built by one run of the suite); ~30-60 min on 2 cores.
# Verdicts per module in benchmarks/results/mutation_sample.json. MUTATION_ARGS="--only learn/log.py" picks modules.
MUTATION_ARGS ?=
mutation-sample: setup
	$(BIN)/python -c "import pytest_cov" 2>/dev/null || $(BIN)/python -m pip install --quiet "pytest-cov>=5"
	nice -n 10 $(BIN)/python tools/mutation_sample.py --build-map $(MUTATION_ARGS)

# Planted one-line bugs (tools/planted_bugs.py), each alone in a scratch copy: the tests must catch every one
# (~5 min); verdicts in benchmarks/results/planted_bugs.json. PLANTED_ARGS="--only penalty" picks bugs by name.
PLANTED_ARGS ?=
.PHONY: planted-bugs
planted-bugs: setup
	$(BIN)/python tools/planted_bugs.py $(PLANTED_ARGS)

bench: setup          # core model: world, DP, env, LoS, scaling (~2 min)
	$(BIN)/python benchmarks/run_all.py

bench-learn: setup    # channel learning and localization, 10 seeds (~5 min); from imported campaigns (~5 min)
	$(BIN)/python benchmarks/bench_localization.py
	$(BIN)/python benchmarks/bench_campaign.py

bench-agents: setup   # real episodes to 95 %, 10 seeds (~25 min), and our DQN vs Stable-Baselines3 (~10 min)
	$(BIN)/python benchmarks/sample_efficiency.py
	$(BIN)/python benchmarks/bench_dqn_sb3.py

bench-map: setup      # map-dqn, dqn, dqn-raw (10 seeds each, ~45 min on one core), speed, memory, ablation (BENCH_MAP_ARGS="--from DIR" reuses a reproduce run)
	$(BIN)/python benchmarks/bench_map_dqn.py $(BENCH_MAP_ARGS)

bench-sweep: setup    # 1 vs 2 local workers (~3 min)
	$(BIN)/python benchmarks/sweep_speedup.py

bench-suite: setup    # scenario suite: lattice sizes, world-build and DP times over 30 scenarios (~10 s)
	$(BIN)/python benchmarks/suite_budget.py

bench-generalize: setup  # model-aided planning and DQN on 30 random scenarios x 3 seeds (~21 min here; target <= 45 min)
	$(BIN)/python benchmarks/generalization.py

bench-fleet: setup     # fleets: yardstick (exact vs best known vs bound), fleet methods on fleet-paper, a fleet suite (~1.5 h)
	$(BIN)/skyharvest scenarios --n 10 --seed 51 --uavs 3 --out results/suite-s51u3 --force
	$(BIN)/python benchmarks/bench_fleet.py --parts yardstick,planning,dqn,iql,timing
	$(BIN)/python benchmarks/bench_fleet.py --parts suite --suite results/suite-s51u3

bench-speed: setup     # the speed targets: paper, paper-fine and a 3,111-cell lattice, each command alone, medians of 3 (~25 min)
	$(BIN)/python benchmarks/bench_speed.py

bench-scale: setup     # where time and memory go, per phase, for every method at 221 / 1,271 / 3,111 cells and 6 / 10 / 20 nodes (~12 min)
	$(BIN)/python benchmarks/bench_scale.py

bench-ray: setup       # reproduce --quick and a small generalization run on a local two-node Ray cluster vs the local backend (~12 min)
	$(BIN)/python benchmarks/ray_cluster.py --job reproduce --quick --job generalization --n 4 --seeds 1 --gen-args "--dqn-scenarios 0"

bench-in-flight: setup  # what the real flights collect: in-flight replanning vs today's methods; paper, ray-traced, a 30-scenario suite (~1 h)
	$(BIN)/skyharvest scenarios --n 30 --seed 31 --out results/suite-s31 --force
	$(BIN)/python benchmarks/bench_in_flight.py --suite results/suite-s31

bench-raytraced: setup   # ray-traced paper world: cold build, build from the cache (~2 min)
	$(BIN)/python benchmarks/bench_raytraced.py

study-raytraced: setup   # four methods x 10 seeds on the ray-traced paper scenario, with map errors (hours)
	$(BIN)/python benchmarks/raytraced_study.py --out results/raytraced-study

bench-all: bench bench-learn bench-agents bench-map bench-sweep bench-suite

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info mutants
