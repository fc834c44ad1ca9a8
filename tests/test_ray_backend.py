"""The Ray backend's use of Ray, against a stand-in ``ray`` module (a real Ray start takes seconds; the sweep
through a real one is test_tracking.py::test_ray_backend_matches_the_local_one, marked ``ray``): ``jobs`` is
checked before anything starts, a local Ray gets ``jobs`` CPUs and no dashboard and is shut down after the
sweep, and every run's result is yielded as its task finishes."""

import os
import sys

import pytest

from skyharvest.errors import SkyharvestError
from skyharvest.experiments.ray_backend import RayBackend


class StandInRay:
    """The calls RayBackend makes, recorded; tasks finish in the reverse order of their submission."""

    def __init__(self, initialized=False):
        self.calls, self.initialized = [], initialized

    def is_initialized(self):
        return self.initialized

    def init(self, **kwargs):
        self.calls.append(("init", kwargs))
        self.initialized = True

    def shutdown(self):
        self.calls.append(("shutdown",))
        self.initialized = False

    def remote(self, **options):
        def wrap(fn):
            self.calls.append(("remote", options, fn.__name__))
            return type("Task", (), {"remote": staticmethod(lambda *args: (fn.__name__, args))})
        return wrap

    def wait(self, pending, num_returns=1):
        return pending[-num_returns:], pending[:-num_returns]

    def get(self, ref):
        return ref


def test_jobs_below_one_are_refused_before_ray_starts(monkeypatch):
    # catches: ray_backend.py `if jobs < 1:` -> `jobs <= 1` (one CPU, the default, refused)
    ray = StandInRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    with pytest.raises(SkyharvestError, match=r"^`jobs` must be >= 1 \(got 0\)$"):
        RayBackend(jobs=0)
    assert RayBackend(jobs=1).jobs == 1 and ray.calls == []


def test_a_local_ray_runs_every_spec_and_is_shut_down(monkeypatch, tmp_path):
    # catches: ray_backend.py `"include_dashboard": False` -> `True`; `yield ray.get(done[0])` -> `done[1]`
    ray = StandInRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    out = list(RayBackend(jobs=3).map(["a", "b", "c"], str(tmp_path), {"k": 1}))
    where, cwd = str(tmp_path.resolve()), os.getcwd()
    assert out == [("_run_from", (cwd, s, where, {"k": 1}, False)) for s in ("c", "b", "a")]  # as they finish
    assert ray.calls == [("init", {"log_to_driver": False, "num_cpus": 3, "include_dashboard": False}),
                         ("remote", {"num_cpus": 1}, "_run_from"), ("shutdown",)]


def test_a_ray_already_running_is_used_as_it_is_and_left_running(monkeypatch, tmp_path):
    ray = StandInRay(initialized=True)
    monkeypatch.setitem(sys.modules, "ray", ray)
    out = list(RayBackend(jobs=2, address="ray://head:10001").map(["a"], str(tmp_path), {}, tensorboard=True))
    assert out == [("_run_from", (os.getcwd(), "a", str(tmp_path.resolve()), {}, True))]
    assert ray.calls == [("remote", {"num_cpus": 1}, "_run_from")] and ray.initialized


def test_a_task_runs_from_the_drivers_directory(monkeypatch, tmp_path):
    # catches: a worker of an external cluster starting elsewhere, so `sweep my.toml` finds no scenario file
    # (ray_backend.py `_run_from` without its os.chdir(cwd))
    from skyharvest.experiments import ray_backend

    seen = []
    monkeypatch.setattr(ray_backend, "run_one", lambda *args: seen.append((os.getcwd(), args)) or "done")
    (tmp_path / "driver").mkdir()
    monkeypatch.chdir(tmp_path)
    assert ray_backend._run_from(str(tmp_path / "driver"), "spec", "/out", {}, False) == "done"
    assert seen == [(str(tmp_path / "driver"), ("spec", "/out", {}, False))]
