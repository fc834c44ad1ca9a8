"""Measurement campaigns (docs/model.md section 11): CSV / Parquet in and out, every bad file refused in
one line naming the row and column, the same estimates after export -> import, and a campaign of
off-lattice points built here from the channel formula localizes the nodes."""

import contextlib
import io
import json
import math

import numpy as np
import pytest

from skyharvest.settings import TrainConfig
from skyharvest.agents.train import train
from skyharvest.cli import main
from skyharvest.errors import LearningError, SkyharvestError
from skyharvest.learn.campaign import read_campaign, write_campaign
from skyharvest.learn.pipeline import fly_random_safe
from skyharvest.learn.learner import WorldLearner
from skyharvest.learn.log import MeasurementLog
from skyharvest.planner import optimal_plan

from conftest import write_tiny

HEADER = "flight,x,y,node,gain_db"


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg and "Traceback" not in msg
    return msg


def _random_log(scenario, rng, rows=200, flights=3) -> MeasurementLog:
    """Rows at arbitrary (off-lattice) points of the map, with awkward floats."""
    log = MeasurementLog.for_scenario(scenario)
    lx, ly = scenario.city.size
    xy = rng.uniform(0, 1, (rows, 2)) * [lx, ly]
    xy[0] = [0.1 + 0.2, 1 / 3]  # floats whose short decimal forms are not exact
    xy[1] = [lx, ly]  # the map's corner is inside (borders included)
    log.add(xy, rng.integers(0, len(scenario.nodes_xy), rows), rng.normal(-90, 12, rows),
            rng.integers(0, flights, rows) * 7)
    return log


def _same_rows(a: MeasurementLog, b: MeasurementLog) -> None:
    for x, y in zip(a.arrays, b.arrays):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


# ---- the format ---------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_write_read_round_trip_is_bit_for_bit(paper, rng, tmp_path, suffix):
    log = _random_log(paper, rng)
    path = write_campaign(log, tmp_path / f"c{suffix}", paper.uav.altitude)
    back = read_campaign(path, paper)
    _same_rows(log, back)
    assert back.fingerprint == log.fingerprint and back.n_flights == 3
    before = path.read_bytes()
    with pytest.raises(SkyharvestError, match="already exists"):
        write_campaign(log, path)
    assert path.read_bytes() == before


def test_a_hand_written_csv_reads_as_written(paper, tmp_path):
    # Columns in another order, z given, spaces, a spreadsheet's BOM, a blank line, integral floats.
    p = tmp_path / "hand.csv"
    p.write_text("\ufeffnode, gain_db ,x,y,flight,z\n"
                 "1,-80.5,10.5,20.25,3,60\n"
                 "\n"
                 "5, -101 ,599.75,0,3.0,60.0000000001\n", encoding="utf-8")
    log = read_campaign(p, paper)
    np.testing.assert_array_equal(log.uav_xy, [[10.5, 20.25], [599.75, 0.0]])
    assert log.node.tolist() == [1, 5] and log.gain_db.tolist() == [-80.5, -101.0]
    assert log.flight.tolist() == [3, 3] and log.n_flights == 1
    assert log.node.dtype == np.int64 and log.flight.dtype == np.int64


def test_export_writes_the_documented_header(paper, rng, tmp_path):
    log = _random_log(paper, rng, rows=3)
    text = write_campaign(log, tmp_path / "c.csv", 60.0).read_text().splitlines()
    assert text[0] == HEADER + ",z" and len(text) == 4
    f, x, y, k, g, z = text[1].split(",")
    assert (int(f), float(x), float(y), int(k), float(g), float(z)) == (
        log.flight[0], *log.uav_xy[0], log.node[0], log.gain_db[0], 60.0)
    assert write_campaign(log, tmp_path / "noz.csv").read_text().splitlines()[0] == HEADER


GOOD = "0,100,100,0,-80"
BAD_CSV = [  # (file text, words the one error line must hold)
    ("", ["empty file"]),
    (HEADER + "\n", ["no measurements"]),
    ("flight,x,y,gain_db\n0,1,2,-80\n", ["missing column 'node'"]),
    (HEADER + ",rssi\n" + GOOD + ",1\n", ["unknown column 'rssi'"]),
    ("flight,x,y,node,node,gain_db\n0,1,2,0,0,-80\n", ["'node' appears twice"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,abc\n", ["row 2 (line 3)", "column gain_db", "'abc'"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,\n", ["row 2 (line 3)", "column gain_db", "empty"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,nan\n", ["row 2", "column gain_db", "finite"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,-inf\n", ["row 2", "column gain_db"]),
    (HEADER + f"\n{GOOD}\n0,100,100,6,-80\n", ["row 2", "column node", "0..5"]),
    (HEADER + f"\n{GOOD}\n0,100,100,-1,-80\n", ["row 2", "column node"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1.5,-80\n", ["row 2", "column node"]),
    (HEADER + f"\n{GOOD}\n-1,100,100,1,-80\n", ["row 2", "column flight", ">= 0"]),
    (HEADER + f"\n{GOOD}\n0.5,100,100,1,-80\n", ["row 2", "column flight", "whole number"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,500\n", ["row 2 (line 3)", "column gain_db", "[-1000, 0]", "(got '500')"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,0.25\n", ["row 2", "column gain_db", "above 0 dB is not a path-loss"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1,-1000.5\n", ["row 2", "column gain_db", "[-1000, 0]"]),
    (HEADER + f"\n{GOOD}\n9007199254740991,100,100,1,-80\n", ["row 2", "column flight", "<= 1000000000"]),
    (HEADER + f"\n{GOOD}\n1000000001,100,100,1,-80\n", ["row 2", "column flight", "<= 1000000000"]),
    (HEADER + f"\n{GOOD}\n0,600.5,100,1,-80\n", ["row 2", "column x", "[0, 600]"]),
    (HEADER + f"\n{GOOD}\n0,100,-3,1,-80\n", ["row 2", "column y", "[0, 800]"]),
    (HEADER + f"\n{GOOD}\n0,1e999,100,1,-80\n", ["row 2", "column x"]),
    (HEADER + ",z\n" + GOOD + ",60\n0,100,100,1,-80,50\n", ["row 2 (line 3)", "column z", "altitude 60"]),
    (HEADER + ",z\n" + GOOD + ",\n", ["row 1 (line 2)", "column z", "empty"]),
    (HEADER + f"\n{GOOD}\n0,100,100,1\n", ["line 3", "4 fields", "header has 5"]),
    (HEADER + f"\n{GOOD}\n\n\n0,100,x,1,-80\n", ["row 2 (line 5)", "column y"]),  # blank lines keep numbering
    # the first bad cell in file order wins: row 2 before row 3, and within a row the column order
    (HEADER + f"\n{GOOD}\n0,-1,100,9,-80\n0,100,100,1,oops\n", ["row 2", "column x"]),
]


@pytest.mark.parametrize("text, words", BAD_CSV)
def test_bad_csv_is_refused_in_one_line(paper, tmp_path, text, words):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(LearningError) as exc:
        read_campaign(p, paper)
    msg = _one_line(exc)
    assert "bad.csv" in msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("content, word", [(b"\xff\xfe\x00garbage", "UTF-8"), (b"a\x00b\n1", "unknown column")])
def test_binary_csv_is_refused(paper, tmp_path, content, word):
    p = tmp_path / "bin.csv"
    p.write_bytes(content)
    with pytest.raises(LearningError) as exc:
        read_campaign(p, paper)
    assert word in _one_line(exc)


def test_bad_paths_and_parquet_files(paper, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    for name, word in (("c.txt", ".csv or .parquet"), ("none.csv", "not found"), ("none.parquet", "not found")):
        with pytest.raises(LearningError) as exc:
            read_campaign(tmp_path / name, paper)
        assert word in _one_line(exc)
    torn = tmp_path / "torn.parquet"
    torn.write_bytes(b"PAR1 not really")
    with pytest.raises(LearningError) as exc:
        read_campaign(torn, paper)
    assert "Parquet" in _one_line(exc)
    table = pa.table({"flight": [0, 0], "x": [1.0, 2.0], "y": [1.0, None], "node": [0, 1], "gain_db": [-80.0, -81.0]})
    pq.write_table(table, tmp_path / "null.parquet")
    with pytest.raises(LearningError) as exc:
        read_campaign(tmp_path / "null.parquet", paper)
    msg = _one_line(exc)
    assert "row 2, column y" in msg and "empty" in msg
    pq.write_table(table.drop_columns(["node"]), tmp_path / "nonode.parquet")
    with pytest.raises(LearningError, match="missing column 'node'"):
        read_campaign(tmp_path / "nonode.parquet", paper)


# ---- the command line -----------------------------------------------------------------------------
def _error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skyharvest: error: ")
    return err[0]


@pytest.mark.parametrize("text, words", [BAD_CSV[5], BAD_CSV[9], BAD_CSV[17], BAD_CSV[0]])
def test_cli_refuses_a_bad_campaign_and_writes_nothing(tmp_path, capsys, monkeypatch, text, words):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.csv").write_text(text)
    msg = _error(["localize", "paper", "--measurements", "bad.csv", "--export-measurements", "out.csv",
                  "--save-log", "log.npz", "--plot", "fig.png"], capsys)
    assert all(w in msg for w in words) and "--measurements bad.csv" in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_cli_option_errors(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "c.csv").write_text(HEADER + "\n" + GOOD + "\n")
    assert ".csv or .parquet" in _error(["localize", "paper", "--export-measurements", "m.txt"], capsys)
    assert "not both" in _error(["localize", "paper", "--measurements", "c.csv", "--log", "x.npz"], capsys)
    assert "--flights" in _error(["localize", "paper", "--flights", "0"], capsys)  # nothing to learn from
    (tmp_path / "taken.csv").write_text("keep")
    assert "already exists" in _error(["localize", "paper", "--export-measurements", "taken.csv"], capsys)
    assert (tmp_path / "taken.csv").read_text() == "keep"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """`localize paper --flights 1 --seed 3` with its measurements exported."""
    d = tmp_path_factory.mktemp("export")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["localize", "paper", "--flights", "1", "--seed", "3", "--json", "--export-measurements",
                     str(d / "c.csv"), "--save-log", str(d / "log.npz")]) == 0
    return json.loads(buf.getvalue()), d


def test_export_equals_the_flown_log(exported, paper):
    js, d = exported
    log = MeasurementLog.load(d / "log.npz")
    _same_rows(read_campaign(d / "c.csv", paper), log)
    assert js["measurements"] == len(log) and log.n_flights == 1 and set(log.flight.tolist()) == {0}


def test_round_trip_gives_the_same_estimates(exported, paper, tmp_path, capsys):
    """(Parquet carries the same arrays bit for bit, test above, hence the same estimates too.)"""
    js, d = exported
    again = tmp_path / "again.parquet"
    assert main(["localize", "paper", "--measurements", str(d / "c.csv"), "--seed", "3", "--json",
                 "--export-measurements", str(again)]) == 0
    back = json.loads(capsys.readouterr().out)
    assert back["estimates"] == js["estimates"]  # positions, objectives and errors, exactly
    assert back["channel_rmse_db"] == js["channel_rmse_db"]
    assert (back["flights"], back["new_flights"], back["measurements"]) == (1, 0, js["measurements"])
    _same_rows(read_campaign(again, paper), read_campaign(d / "c.csv", paper))  # nothing lost or added


def test_measurements_plus_flights_extends_the_campaign(tiny_campaign, tmp_path, capsys):
    path, sc, camp, log = tiny_campaign
    assert main(["localize", path, "--measurements", str(camp), "--flights", "1", "--seed", "3",
                 "--json", "--export-measurements", str(tmp_path / "more.csv")]) == 0
    js = json.loads(capsys.readouterr().out)
    more = read_campaign(tmp_path / "more.csv", sc)
    assert (js["flights"], js["new_flights"]) == (4, 1) and sorted(set(more.flight.tolist())) == [0, 1, 2, 3]
    for a, b in zip(log.arrays, more.arrays):  # the campaign first, unchanged, then the new flight
        assert a.tobytes() == b[: len(a)].tobytes()


def test_an_off_lattice_campaign_localizes_the_nodes(paper, tmp_path, capsys):
    """Measurements at 800 random points (none on the lattice), written from the channel formula
    g = beta - 10 alpha log10(d) + N(0, sigma^2) with the map's LoS, as a user's campaign would be."""
    rng = np.random.default_rng(7)
    lx, ly = paper.city.size
    h = paper.uav.altitude
    xy = rng.uniform([0, 0], [lx, ly], (800, 2))
    nodes = paper.nodes_xy
    uav = np.column_stack([xy, np.full(len(xy), h)])
    ground = np.column_stack([nodes, np.zeros(len(nodes))])
    los = paper.los_index.los_matrix(uav, ground)  # (U, K)
    d = np.sqrt(((xy[:, None, :] - nodes[None]) ** 2).sum(-1) + h**2)
    c = paper.spec.channel
    alpha, beta, sigma = (np.where(los, getattr(c.los, k), getattr(c.nlos, k)) for k in ("alpha", "beta_db", "sigma_db"))
    gain = beta - 10 * alpha * np.log10(d) + sigma * rng.standard_normal(d.shape)
    lines = [HEADER] + [f"{u // 100},{xy[u, 0]},{xy[u, 1]},{k},{gain[u, k]}" for u in range(len(xy))
                        for k in range(len(nodes))]
    (tmp_path / "field.csv").write_text("\n".join(lines) + "\n")
    assert main(["localize", "paper", "--measurements", str(tmp_path / "field.csv"), "--seed", "0", "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    errors = [e["error_m"] for e in js["estimates"]]
    assert len(errors) == 4 and max(errors) < 3.0, errors
    # and the error is the distance to the scenario's node, recomputed here
    for e in js["estimates"]:
        assert e["error_m"] == pytest.approx(math.dist(e["position"], nodes[e["node"]]), abs=1e-9)


# ---- a training run that starts from a campaign --------------------------------------------------
SMALL = {"dqn": {"hidden": [32, 32], "learning_starts": 32, "batch_size": 32, "updates_per_step": 2},
         "model": {"sim_episodes": 16, "sim_parallel": 8},
         "learning": {"max_iter": 100, "warm_iter": 30, "grid_step": 10.0}}


@pytest.fixture(scope="module")
def tiny_campaign(tmp_path_factory):
    from skyharvest.scenario import load_scenario

    d = tmp_path_factory.mktemp("tc")
    path = write_tiny(d, battery=6.0)
    sc = load_scenario(path)
    log = MeasurementLog.for_scenario(sc)
    fly_random_safe(sc.world(), log, 3, seed=11)  # flights 0, 1, 2
    return path, sc, write_campaign(log, d / "camp.csv", sc.uav.altitude), log


def test_planning_run_flies_the_campaign_world_optimum_first(tiny_campaign, tmp_path):
    path, sc, camp, log = tiny_campaign
    cfg = TrainConfig.from_dict(json.loads(json.dumps(SMALL)))
    out = tmp_path / "run"
    res = train(path, "model-aided-dp", 5, 2, cfg, out=out, measurements=camp)
    assert len(res.curve) == 2 and [c["real_episodes"] for c in res.curve] == [1, 2]  # campaign not counted
    assert res.prior_measurements == {"rows": len(log), "flights": 3, "sha256": log.digest()}
    assert json.loads((out / "result.json").read_text())["prior_measurements"]["rows"] == len(log)
    final = MeasurementLog.load(out / "measurements.npz")
    for a, b in zip(log.arrays, final.arrays):  # the campaign's rows come first, unchanged
        assert a.tobytes() == b[: len(a)].tobytes()
    assert sorted(set(final.flight[len(log):].tolist())) == [3, 4]  # real episodes 1, 2 after the ids 0..2
    # real episode 1 flew the optimum of the world learned from the campaign alone
    plan = optimal_plan(WorldLearner(sc, seed=5, config=cfg.learning).update(log))
    world = sc.world()
    flown = final.uav_xy[final.flight == 3][:: len(sc.nodes_xy)]
    expect = np.concatenate([world.step_points(p, a) for p, a in _states(world, plan.actions)])
    np.testing.assert_array_equal(flown, expect)


def _states(world, actions):
    p = world.lattice.start_index
    for a in actions:
        yield p, a
        p = int(world.lattice.neighbor[p, a])


def test_model_aided_dqn_starts_from_a_campaign_and_resumes(tiny_campaign, tmp_path):
    path, sc, camp, log = tiny_campaign
    cfg = TrainConfig.from_dict(json.loads(json.dumps(SMALL)))
    whole = train(sc, "model-aided", 1, 2, cfg, measurements=log)
    out = tmp_path / "r"
    train(sc, "model-aided", 1, 2, cfg, out=out, measurements=camp, stop_after=1)
    resumed = train(sc, "model-aided", 1, 2, cfg, out=out, resume=True, measurements=camp)
    assert [c["actions"] for c in resumed.curve] == [c["actions"] for c in whole.curve]
    assert resumed.localization_error_m == whole.localization_error_m
    # without the campaign, the learned world after episode 1 differs (it has 3 flights fewer)
    plain = train(sc, "model-aided", 1, 1, cfg)
    assert plain.localization_error_m != whole.curve[0]["localization_error_m"]


def test_train_refuses_campaign_misuse(tiny_campaign, tmp_path, capsys):
    path, sc, camp, log = tiny_campaign
    cfg = TrainConfig.from_dict(json.loads(json.dumps(SMALL)))
    with pytest.raises(SkyharvestError, match="learns no world"):
        train(sc, "dqn", 0, 1, cfg, measurements=camp)
    out = tmp_path / "r"
    train(sc, "model-aided-dp", 0, 2, cfg, out=out, measurements=camp, stop_after=1)
    other = MeasurementLog.for_scenario(sc)
    other.extend(log)
    other.add([[50.0, 50.0]], [0], [-70.0], 9)
    with pytest.raises(SkyharvestError, match="another `measurements` campaign"):
        train(sc, "model-aided-dp", 0, 2, cfg, out=out, resume=True, measurements=other)
    with pytest.raises(SkyharvestError, match="another `measurements` campaign"):
        train(sc, "model-aided-dp", 0, 2, cfg, out=out, resume=True)
    assert "learns no world" in _error(["train", path, "--method", "dqn", "--real-episodes", "1",
                                        "--measurements", str(camp)], capsys)
    bad = tmp_path / "bad.csv"
    bad.write_text(HEADER + "\n0,50,50,7,-80\n")
    msg = _error(["train", path, "--method", "model-aided-dp", "--real-episodes", "1", "--measurements", str(bad),
                  "--out", str(tmp_path / "never")], capsys)
    assert "row 1 (line 2), column node" in msg and not (tmp_path / "never").exists()


# ---- hardening: impossible gains, the flight-id bound, special files, failed writes -----------------------
def test_a_campaign_of_impossible_gains_is_refused(paper, tmp_path):
    """All gains +500 dB would place every node at one point: refused at the first row, and 0 dB (the
    bound itself) is accepted."""
    p = tmp_path / "loud.csv"
    p.write_text(HEADER + "\n" + "".join(f"0,{10 * i},{20 * i},{i % 6},500\n" for i in range(1, 30)))
    with pytest.raises(LearningError) as exc:
        read_campaign(p, paper)
    assert "row 1 (line 2), column gain_db" in _one_line(exc)
    p.write_text(HEADER + "\n0,10,20,1,0\n0,10,20,2,-1000\n")
    assert read_campaign(p, paper).gain_db.tolist() == [0.0, -1000.0]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_export_and_import_agree_on_the_flight_id_bound(paper, tmp_path, suffix):
    from skyharvest import limits

    log = MeasurementLog.for_scenario(paper)
    log.add([[1.5, 2.5], [3.0, 4.0]], [0, 1], [-80.0, -81.0], [0, limits.MAX_FLIGHT_ID])
    back = read_campaign(write_campaign(log, tmp_path / f"c{suffix}", paper.uav.altitude), paper)
    _same_rows(log, back)
    with pytest.raises(LearningError, match="no new flight id is left"):
        back.next_flight()  # a run cannot number a flight its own export would refuse


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_fifo_or_directory_as_campaign_is_refused_without_blocking(paper, tmp_path, suffix):
    import os
    import threading

    fifo = tmp_path / f"fifo{suffix}"
    os.mkfifo(fifo)
    caught = []

    def read():
        try:
            read_campaign(fifo, paper, option="--measurements")
        except LearningError as exc:
            caught.append(str(exc))

    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(20)
    assert not t.is_alive(), "reading a FIFO blocked"
    assert len(caught) == 1 and caught[0].startswith(f"--measurements {fifo}: ") and "not a regular file" in caught[0]
    (tmp_path / f"dir{suffix}").mkdir()
    with pytest.raises(LearningError, match="a directory") as exc:
        read_campaign(tmp_path / f"dir{suffix}", paper)
    _one_line(exc)


def test_a_parquet_file_of_too_many_rows_is_refused_on_its_footer(paper, tmp_path, monkeypatch):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from skyharvest.learn import campaign

    n = 50
    pq.write_table(pa.table({"flight": [0] * n, "x": [1.0] * n, "y": [1.0] * n, "node": [0] * n,
                             "gain_db": [-80.0] * n}), tmp_path / "big.parquet")
    monkeypatch.setattr(campaign, "_MAX_PARQUET_ROWS", n - 1)
    monkeypatch.setattr(pq, "read_table", lambda *a, **k: pytest.fail("read the table before checking its size"))
    with pytest.raises(LearningError, match=f"{n} rows, over the limit of {n - 1}") as exc:
        read_campaign(tmp_path / "big.parquet", paper)
    _one_line(exc)
    monkeypatch.setattr(campaign, "_MAX_PARQUET_ROWS", n)
    monkeypatch.setattr(campaign, "_MAX_PARQUET_BYTES", 100)  # 5 columns x 50 rows x 8 bytes unpack to more
    with pytest.raises(LearningError, match="once decompressed, over the limit of 100") as exc:
        read_campaign(tmp_path / "big.parquet", paper)
    _one_line(exc)


def test_a_failed_export_names_the_destination(paper, rng, tmp_path, monkeypatch):
    from pathlib import Path

    def full(self, *a, **k):
        raise OSError(28, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    dest = tmp_path / "out.csv"
    with pytest.raises(SkyharvestError) as exc:
        write_campaign(_random_log(paper, rng, rows=5), dest, paper.uav.altitude)
    msg = _one_line(exc)
    assert str(dest) in msg and "No space left" in msg and ".tmp" not in msg
    assert list(tmp_path.iterdir()) == []
