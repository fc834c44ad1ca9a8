"""The method registry is the one list of methods: a method registered there is trainable, sweepable and
reported with its label and colour, and the built-in methods keep their names, labels and order."""

from pathlib import Path

import pytest

from skyharvest.agents import registry
from skyharvest.agents.context import Method, RunContext
from skyharvest.errors import SkyharvestError
from skyharvest.experiments.report import curves_frame, figure_curves, load_runs, make_report
from skyharvest.experiments.sweep import sweep
from skyharvest.planner import optimal_plan

from conftest import write_tiny

LABEL = "toy: the exact optimum, every flight"


class Toy:
    """Flies the true world's DP optimum: a method in a dozen lines, so the test is about the registry."""

    def __init__(self, ctx: RunContext):
        self.ctx = ctx
        self.plan = optimal_plan(ctx.world, ctx.safety).actions
        self.flown = 0

    def real_episode(self, e: int) -> None:
        self.ctx.fly_plan(self.plan)
        self.flown += 1

    def evaluation_actions(self) -> list[int]:
        return list(self.plan)

    def episode_info(self) -> dict:
        return {"flown": self.flown}

    def localization_error(self):
        return None

    def estimated_positions(self):
        return None

    def measurement_log(self):
        return None

    def state_dict(self) -> dict:
        return {"flown": self.flown}

    def load_state_dict(self, d: dict) -> None:
        self.flown = int(d["flown"])


@pytest.fixture
def toy():
    spec = registry.register(registry.MethodSpec("toy", LABEL, "tab:brown", False, Toy))
    yield spec
    registry.unregister("toy")
    assert "toy" not in registry.names()


def test_builtin_methods_in_report_order():
    assert registry.names() == ("model-aided", "model-aided-dp", "model-aided-mpc", "map-dqn", "map-dqn-mlp", "dqn",
                                "dqn-raw", "fleet-model-aided-dp", "fleet-model-aided-dqn", "fleet-iql")
    assert [s.name for s in registry.specs() if s.learns_world] == ["model-aided", "model-aided-dp", "model-aided-mpc",
                                                                     "fleet-model-aided-dp", "fleet-model-aided-dqn"]
    assert [s.name for s in registry.specs() if s.fleet] == ["fleet-model-aided-dp", "fleet-model-aided-dqn", "fleet-iql"]
    assert registry.label("dqn-raw") == "standard DQN, raw state (paper's baseline)"
    assert registry.color("model-aided") == "tab:red"
    assert registry.label("gone") == "gone" and registry.color("gone") is None  # a run of a removed method
    with pytest.raises(SkyharvestError, match="unknown method 'nope'"):
        registry.spec("nope")


def test_every_name_list_reads_the_registry(toy):
    from skyharvest.agents import train
    from skyharvest.cli import build_parser

    for names in (registry.METHODS, train.METHODS):
        assert "toy" in names and list(names)[-1] == "toy"
    with pytest.raises(ValueError, match="already registered"):
        registry.register(toy)
    args = build_parser().parse_args(["train", "paper", "--method", "toy", "--real-episodes", "1"])
    assert args.method == "toy"


def test_registered_toy_method_is_trained_swept_and_reported_with_its_label(toy, tmp_path):
    sc = write_tiny(tmp_path)
    out = tmp_path / "sw"
    counts = sweep([sc], ["toy", "dqn"], 2, "toy=3,dqn=2", out, progress=False,
                   config={"dqn": {"hidden": [16], "learning_starts": 16, "updates_per_step": 1, "batch_size": 16}})
    assert counts == {"total": 4, "skipped": 0, "ok": 4, "error": 0}
    runs = load_runs(out)
    toy_runs = [r for r in runs if r["method"] == "toy"]
    assert len(toy_runs) == 2 and all(c["score"] == pytest.approx(1.0) for r in toy_runs for c in r["curve"])
    assert [c["flown"] for c in toy_runs[0]["curve"]] == [1, 2, 3]  # its episode_info is in the curve
    written = make_report(out)
    md = Path(written["summary_md"]).read_text()
    assert LABEL in md and md.index("standard DQN") < md.index(LABEL)  # the registry's order: toy came last
    fig = figure_curves(curves_frame(runs), sc)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    line = handles[labels.index(f"{LABEL} (n=2)")]
    assert line.get_color() == "tab:brown"


def test_measurements_are_for_methods_that_learn_a_world(toy, tmp_path):
    from skyharvest.agents.train import train

    with pytest.raises(SkyharvestError, match="toy learns no world; use model-aided or model-aided-dp"):
        train(write_tiny(tmp_path), "toy", 0, 1, measurements=tmp_path / "none.npz")


def test_builtin_methods_are_methods():
    """Every built-in constructor returns an object with all of ``Method``'s calls."""
    from skyharvest.agents.algorithm1 import ModelAidedDQN
    from skyharvest.agents.baselines import MapDQN, StandardDQN
    from skyharvest.agents.planning import ModelAidedPlanning

    calls = [n for n in vars(Method) if not n.startswith("_")]
    assert len(calls) == 8
    for cls in (ModelAidedDQN, ModelAidedPlanning, StandardDQN, MapDQN, Toy):
        assert all(callable(getattr(cls, n, None)) for n in calls), cls


def test_methods_list_prints_as_the_live_names(toy):
    """`METHODS` shows as the tuple of the names registered now (a toy registered after import included), as in
    a message or a debugger."""
    # catches: registry.py _Names.__repr__ `return repr(names())` -> `return None` (repr raises TypeError)
    want = ("('model-aided', 'model-aided-dp', 'model-aided-mpc', 'map-dqn', 'map-dqn-mlp', 'dqn', 'dqn-raw', "
            "'fleet-model-aided-dp', 'fleet-model-aided-dqn', 'fleet-iql', 'toy')")
    assert repr(registry.METHODS) == want and f"{registry.METHODS}" == want
