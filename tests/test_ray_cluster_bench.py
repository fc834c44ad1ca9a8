"""benchmarks/ray_cluster.py's run comparison, on hand-written run records (no Ray started)."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("ray_cluster_bench", ROOT / "benchmarks" / "ray_cluster.py")
rc = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rc)


def _record(out: Path, actions, seconds: float) -> dict:
    """A run record as a sweep writes it: the scenario under the sweep's own folder, timing keys."""
    return {"status": "ok", "run_id": "s0__model-aided-dp__seed0", "scenario_arg": f"{out}/suite/s0.toml",
            "optimum": 90.5, "seconds": seconds,
            "curve": [{"real_episodes": 1, "score": 0.75, "actions": actions, "seconds": seconds / 2}]}


def _write(out: Path, name: str, rec: dict) -> None:
    (out / "sweep" / "runs").mkdir(parents=True, exist_ok=True)
    (out / "sweep" / "runs" / name).write_text(json.dumps(rec))


def test_same_runs_despite_timings_and_folders(tmp_path):
    a, b = tmp_path / "local", tmp_path / "ray"
    _write(a, "r.json", _record(a.resolve(), [0, 2, 1], 3.0))
    _write(b, "r.json", _record(b.resolve(), [0, 2, 1], 9.5))
    c = rc.compare_runs(a, b)
    assert (c["runs_local"], c["runs_ray"]) == (1, 1)
    assert c["curves_identical"] and c["records_identical"]


def test_a_changed_action_and_a_missing_run_are_reported(tmp_path):
    a, b = tmp_path / "local", tmp_path / "ray"
    _write(a, "r.json", _record(a.resolve(), [0, 2, 1], 3.0))
    _write(b, "r.json", _record(b.resolve(), [0, 1, 2], 3.0))
    _write(a, "extra.json", _record(a.resolve(), [3], 1.0))
    _write(b, "boom.error.json", {"status": "error"})
    c = rc.compare_runs(a, b)
    assert c["curves_differ"] == ["sweep/runs/r.json"]
    assert c["records_differ"] == [{"run": "sweep/runs/r.json", "keys": ["curve"]}]
    assert c["only_local"] == ["sweep/runs/extra.json"] and c["only_ray"] == []
    assert c["failed"] == {"local": 0, "ray": 1}
    assert not c["curves_identical"] and not c["records_identical"]


def test_commands_differ_only_in_backend(tmp_path):
    class A:
        quick, n, seeds, gen_args = True, 2, 1, "--dqn-scenarios 0"
    local = rc.job_command("reproduce", "local", tmp_path, "127.0.0.1:6379", A)
    ray = rc.job_command("reproduce", "ray", tmp_path, "127.0.0.1:6379", A)
    assert local[:local.index("--backend")] == ray[:ray.index("--backend")]
    assert ray[ray.index("--backend"):] == ["--backend", "ray", "--ray-address", "127.0.0.1:6379", "--quiet"]
    gen = rc.job_command("generalization", "local", tmp_path, None, A)
    assert gen[gen.index("--results") + 1] == str(tmp_path / "generalization.json")  # never the committed file
    assert "--dqn-scenarios" in gen and "--quick" in local
