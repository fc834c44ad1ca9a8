"""The command line as a user meets it: JSON output, figures, and one-line errors with exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from skyharvest.cli import main


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "skyharvest.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_oracle_json(capsys):
    assert main(["oracle", "paper", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"optimal_expected_data", "actions", "trajectory"}
    assert out["optimal_expected_data"] == pytest.approx(130.8009, abs=5e-5)
    assert len(out["trajectory"]) == len(out["actions"]) + 1
    assert out["trajectory"][0] == [100.0, 100.0] and out["trajectory"][-1] == [300.0, 400.0]


def test_oracle_on_the_distributed_paper_file_matches_builtin(capsys, tmp_path):
    from conftest import paper_layout

    path = paper_layout(tmp_path / "dist")  # scenarios/paper.toml with its city in ../data/
    assert main(["oracle", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["optimal_expected_data"] == pytest.approx(130.80092633, rel=1e-9)


def test_oracle_plot_is_png_and_not_overwritten(tmp_path, capsys):
    png = tmp_path / "fig.png"
    assert main(["oracle", "paper", "--plot", str(png)]) == 0
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert main(["oracle", "paper", "--plot", str(png)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert png.read_bytes() == data
    assert main(["oracle", "paper", "--plot", str(png), "--force"]) == 0


@pytest.mark.parametrize("args,needle", [
    (["oracle", "missing.toml"], "not found"),
    (["oracle", "paper", "--plot", "x.jpg"], ".png"),
])
def test_bad_input_one_line_exit_2(args, needle, tmp_path):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and needle in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_broken_scenario_file_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((Path(__file__).parents[1] / "src/skyharvest/data/scenarios/paper.toml").read_text()
                   .replace("battery = 20.0", "battery = 20.3"))
    r = run_cli("oracle", str(bad))
    assert r.returncode == 2 and "uav.battery" in r.stderr and r.stderr.count("\n") == 1


def test_help_explains_every_option():
    r = run_cli("oracle", "--help")
    assert r.returncode == 0
    for opt in ("--json", "--plot", "--force", "scenario"):
        assert opt in r.stdout


def test_city_generate_writes_a_loadable_city(tmp_path, capsys):
    from skyharvest.city import generate_city, load_city

    out = tmp_path / "c.json"
    assert main(["city", str(out), "--seed", "4", "--size", "300", "400"]) == 0
    city = load_city(out)
    ref = generate_city(size=(300.0, 400.0), seed=4)
    assert city.size == (300.0, 400.0) and (city.boxes == ref.boxes).all()
    assert main(["city", str(out), "--seed", "5"]) == 2  # never silently overwritten
    assert (load_city(out).boxes == ref.boxes).all()
    assert main(["city", str(tmp_path / "d.json"), "--height-range", "40", "5"]) == 2
    assert "--height-range" in capsys.readouterr().err


def test_library_parameter_names_become_the_flags_the_user_typed():
    from skyharvest.cli import build_parser, flags_of, for_the_command_line

    flags = flags_of(build_parser(), "train")
    assert flags["real_episodes"] == "--real-episodes" and flags["out"] == "--out"
    said = for_the_command_line
    assert said("`out` r: holds a checkpoint; pass `resume=True` to continue it", flags) == \
        "--out r: holds a checkpoint; pass --resume to continue it"
    assert said("`real_episodes` must be >= 1 (got 0)", flags) == "--real-episodes must be >= 1 (got 0)"
    assert said("x: exists; pass `overwrite=True`", flags) == "x: exists; pass --force"  # an alias
    assert said("`plot_dir` is not a flag here", flags) == "plot_dir is not a flag here"  # quotes dropped only
    assert said("real_episodes: no value", flags_of(build_parser(), "sweep")) == "--real-episodes: no value"
    assert said("pass `crs='metric'`", flags_of(build_parser(), "city")) == "pass --crs metric"
    assert said("pass `crs='metric'`", flags) == "pass crs='metric'"  # train has no --crs


def test_train_error_names_the_flag(capsys, tmp_path):
    assert main(["train", "paper", "--method", "dqn", "--real-episodes", "0", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "skyharvest: error: --real-episodes must be a whole number 1..10,000,000 (got 0)"


def test_sweep_without_methods_is_a_usage_error_that_writes_nothing(tmp_path, capsys):
    """`sweep` has no default method list: leaving out --methods is argparse's usage error (exit 2, one line
    naming the flag), before anything is created."""
    # catches: cli/runs.py `p.add_argument("--methods", required=True, ...)` -> `required=False` (None.split:
    # a traceback)
    out = tmp_path / "sw"
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "paper", "--seeds", "1", "--real-episodes", "1", "--out", str(out)])
    assert exc.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "skyharvest sweep: error: the following arguments are required: --methods")
    assert not out.exists()


@pytest.mark.parametrize("failed, rc", [(0, 0), (2, 1)])
def test_reproduce_exit_code_says_whether_every_run_finished(tmp_path, capsys, monkeypatch, failed, rc):
    """`reproduce` exits 0 when every run finished and 1 when some failed (as `sweep` does), after printing the
    counts and the report. The sweep itself (minutes) is replaced by a stand-in with those counts."""
    # catches: cli/runs.py `return 1 if c["error"] else 0` -> `else 1` (a clean reproduction reported as failed)
    import skyharvest.experiments.reproduce as rep

    def fake(out, **kw):
        (Path(out) / "report").mkdir(parents=True)
        (Path(out) / "report" / "summary.md").write_text("# summary\n")
        return {"counts": {"total": 4, "skipped": 1, "ok": 3 - failed, "error": failed},
                "report": {"summary_md": str(Path(out) / "report" / "summary.md")}}

    monkeypatch.setattr(rep, "reproduce", fake)
    out = tmp_path / "r"
    assert main(["reproduce", "--quick", "--out", str(out), "--quiet"]) == rc
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"reproduce {out}: 4 runs (1 already finished, {3 - failed} ran, {failed} failed)"
    assert lines[1:] == ["# summary", f"summary_md: {out / 'report' / 'summary.md'}"]
