"""Plant one-line bugs, one at a time, in a scratch copy of the project and check that the tests catch each.

    python tools/planted_bugs.py [--only NAME ...] [--out FILE]      (or: make planted-bugs)

Each bug is a (file, old line, new line, test files) entry: the scratch copy (src/, tests/, pyproject.toml
in a temporary folder) gets the one-line change, then ``pytest -x`` runs the listed test files (a subset of
``make test``; the bug counts as caught when one of them fails). A test tool (it checks the test suite, it
measures nothing), kept out of benchmarks/; its verdicts go with the other result files, to
benchmarks/results/planted_bugs.json (``--out``), with the benchmarks' common header (benchmarks/harness.py).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import harness  # noqa: E402 (the benchmarks' shared harness: result header, atomic writes)

BUGS = [
    # --- the planted bug classes -------------------------------------------------------------------
    ("penalty: simulated env charges 1 instead of lambda", "src/skyharvest/vector_env.py",
     "reward = np.where(act, data - self.safety.penalty * ~ok, 0.0)", "reward = np.where(act, data - 1.0 * ~ok, 0.0)",
     ["tests/test_vector_env.py"]),
    ("penalty: simulated env never charges it", "src/skyharvest/vector_env.py",
     "reward = np.where(act, data - self.safety.penalty * ~ok, 0.0)", "reward = np.where(act, data, 0.0)",
     ["tests/test_vector_env.py"]),
    ("sampled shadowing: sigma 1 dB for every link", "src/skyharvest/vector_env.py",
     "g = w.mean_gain_db[idx] + w.sigma_db[idx] * self.rng.standard_normal(idx.shape + (w.n_nodes,))",
     "g = w.mean_gain_db[idx] + self.rng.standard_normal(idx.shape + (w.n_nodes,))",
     ["tests/test_vector_env.py"]),
    ("sampled shadowing: the LoS sigma for every link", "src/skyharvest/vector_env.py",
     "g = w.mean_gain_db[idx] + w.sigma_db[idx] * self.rng.standard_normal(idx.shape + (w.n_nodes,))",
     "g = w.mean_gain_db[idx] + w.sigma_db.min() * self.rng.standard_normal(idx.shape + (w.n_nodes,))",
     ["tests/test_vector_env.py"]),
    ("sampled shadowing: points of the chosen, not the executed, action", "src/skyharvest/vector_env.py",
     "idx = w.point_index[self.p, a_exec]  # (n, S)", "idx = w.point_index[self.p, a]  # (n, S)",
     ["tests/test_vector_env.py"]),
    ("sampled shadowing: sum over nodes instead of the TDMA mean", "src/skyharvest/vector_env.py",
     "data = rate_from_snr_db(w.radio.snr_db(g)).mean(axis=(1, 2))",
     "data = rate_from_snr_db(w.radio.snr_db(g)).sum(axis=2).mean(axis=1)",
     ["tests/test_vector_env.py"]),
    ("sweep redo: a failed run counts as finished", "src/skyharvest/experiments/sweep.py",
     "        if not (path.exists() or path.is_symlink()):",
     "        if not (path.exists() or path.is_symlink()) and not path.with_suffix('.error.json').exists():",
     ["tests/test_sweep_failures.py"]),
    ("sweep redo: the error record of a redone run is kept", "src/skyharvest/experiments/run.py",
     "            err_path.unlink()", "            pass",
     ["tests/test_sweep_failures.py"]),
    ("resume: the config is not compared", "src/skyharvest/agents/checkpoint.py",
     'want = {"method": method, "seed": seed, "scenario": scenario_key(ctx.scenario), "config": cfg.to_dict()}',
     'want = {"method": method, "seed": seed, "scenario": scenario_key(ctx.scenario)}',
     ["tests/test_checkpoint.py"]),
    ("resume: the seed is not compared", "src/skyharvest/agents/checkpoint.py",
     'want = {"method": method, "seed": seed, "scenario": scenario_key(ctx.scenario), "config": cfg.to_dict()}',
     'want = {"method": method, "scenario": scenario_key(ctx.scenario), "config": cfg.to_dict()}',
     ["tests/test_checkpoint.py"]),
    ("resume: a checkpoint with more episodes than asked is accepted", "src/skyharvest/agents/checkpoint_check.py",
     "    if isinstance(done, int) and not isinstance(done, bool) and done > total:",
     "    if isinstance(done, int) and not isinstance(done, bool) and done > total + 1:",
     ["tests/test_checkpoint.py"]),
    ("Algorithm 1: the real episode's increment skips the sync check", "src/skyharvest/agents/algorithm1.py",
     "        self._tick()  # line 5", "        self.t += 1  # line 5",
     ["tests/test_algorithm1.py"]),
    ("Algorithm 1: the real episode is not counted", "src/skyharvest/agents/algorithm1.py",
     "        self._tick()  # line 5", "        pass  # line 5",
     ["tests/test_algorithm1.py"]),
    ("Algorithm 1: sync one episode late", "src/skyharvest/agents/schedules.py",
     "    if agent.cfg.tau == 0 and t % agent.cfg.target_sync == 0:",
     "    if agent.cfg.tau == 0 and t % agent.cfg.target_sync == 1:",
     ["tests/test_algorithm1.py"]),
    # --- security and the readers -----------------------------------------------------------------------
    ("checkpoint unpickled (weights_only=False)", "src/skyharvest/agents/checkpoint.py",
     'raw = torch.load(path, map_location="cpu", weights_only=True)',
     'raw = torch.load(path, map_location="cpu", weights_only=False)',
     ["tests/test_checkpoint.py"]),
    ("a garbage run summary counts as finished", "src/skyharvest/experiments/sweep.py",
     '        d = read_json_object(path, "run summary")', '        continue',
     ["tests/test_sweep_failures.py"]),
    # --- mirror tests replaced by references ---------------------------------------------------------------
    ("scoring: the last step's data is dropped", "src/skyharvest/planner.py",
     "        total += float(world.step_data[p, a_exec])",
     "        total += float(world.step_data[p, a_exec]) if b > 2 else 0.0",
     ["tests/test_train.py::test_evaluation_is_the_true_value_of_the_flown_actions"]),
    ("channel RMSE: the classes swapped", "src/skyharvest/learn/pipeline.py",
     '    for key, mask in (("los", true_world.los), ("nlos", ~true_world.los)):',
     '    for key, mask in (("los", ~true_world.los), ("nlos", true_world.los)):',
     ["tests/test_learn_world.py::test_channel_rmse_hand_values"]),
    ("random safe flights choose among all actions", "src/skyharvest/learn/pipeline.py",
     "            safe = np.flatnonzero(env.safe_action_mask())", "            safe = np.arange(5)",
     ["tests/test_learn_world.py::test_random_safe_flights_never_need_the_controller"]),
    ("map encoder: transposed crop", "src/skyharvest/agents/map_features.py",
     "        radio = true_world.step_data[:, 0].reshape(nx, ny)  # lattice index p = i * ny + j",
     "        radio = true_world.step_data[:, 0].reshape(ny, nx).T  # lattice index p = i * ny + j",
     ["tests/test_map_obs_encoder.py"]),
]


def plant(root: Path, file: str, old: str, new: str) -> None:
    path = root / file
    text = path.read_text()
    if text.count(old) != 1:
        raise SystemExit(f"{file}: the line to change occurs {text.count(old)} times: {old!r}")
    path.write_text(text.replace(old, new))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="substrings of bug names to run")
    ap.add_argument("--out", type=Path, default=harness.RESULTS / "planted_bugs.json",
                    help="results JSON (replaced atomically; default benchmarks/results/planted_bugs.json)")
    ap.add_argument("--check", action="store_true",
                    help="only check that every line to change occurs once in the tree (after a refactor); no tests")
    args = ap.parse_args(argv)
    if args.check:
        stale = []
        for name, file, old, _, _ in BUGS:
            path = ROOT / file
            n = path.read_text().count(old) if path.is_file() else 0
            if n != 1:
                stale.append(name)
                print(f"STALE   {name}: {file} holds the line to change {n} times: {old.strip()!r}")
        print(f"{len(BUGS) - len(stale)} of {len(BUGS)} planted bugs apply to this tree")
        return 1 if stale else 0

    rows = []
    for name, file, old, new, tests in BUGS:
        if args.only and not any(s in name for s in args.only):
            continue
        with tempfile.TemporaryDirectory(prefix="planted-") as tmp:
            root = Path(tmp)
            for part in ("src", "tests"):
                shutil.copytree(ROOT / part, root / part, ignore=shutil.ignore_patterns("__pycache__"))
            shutil.copy2(ROOT / "pyproject.toml", root / "pyproject.toml")
            plant(root, file, old, new)
            env = {**os.environ, "PYTHONPATH": str(root / "src"), "OMP_NUM_THREADS": "1"}
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-W", "ignore",
                                *tests], cwd=root, env=env, capture_output=True, text=True)
            failed = re.findall(r"^FAILED (\S+)", r.stdout, re.M)
            rows.append({"bug": name, "file": file, "tests_run": tests, "caught": r.returncode == 1,
                         "caught_by": failed[:1], "exit": r.returncode,
                         "seconds": round(time.perf_counter() - t0, 1)})
            print(f"{'CAUGHT ' if r.returncode == 1 else 'MISSED '} {name}: {failed[:1]}", flush=True)
    harness.write_json(args.out, {**harness.header("planted_bugs", argv), "bugs": rows,
                                  "caught": sum(r["caught"] for r in rows), "total": len(rows),
                                  "note": "timings measured on a shared 2-core machine under load: indicative only"},
                       overwrite=True)
    return 0 if all(r["caught"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
