"""Where a sweep's runs execute: backends, peers behind one call.

A backend is anything with ``label`` (the progress bar's title) and ``map(specs, out_dir, config,
tensorboard=False)``: it runs ``run_one`` for every spec and yields each run's result dict (``run_id``,
``status``, ...) as that run completes, in completion order. Closing the iterator early releases what the
backend started. The sweep's one progress loop consumes any backend; a backend shows no progress itself.

* ``LocalBackend``: in this process (``jobs=1``) or a joblib process pool (loky);
* ``RayBackend`` (``ray_backend.py``): Ray tasks on an existing cluster or a local one.

Dependencies point one way: sweep -> backends -> ray_backend -> run (and sweep -> run); no backend imports
the sweep.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Protocol

from ..errors import SkyharvestError
from .ray_backend import RayBackend
from .run import RunSpec, run_one

BACKENDS = ("local", "ray")


class Backend(Protocol):
    label: str

    def map(self, specs: Iterable[RunSpec], out_dir: str, config: dict,
            tensorboard: bool = False) -> Iterator[dict]: ...


class LocalBackend:
    """The runs in this process one after the other (``jobs=1``), or in ``jobs`` worker processes."""

    label = "sweep"

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise SkyharvestError(f"`jobs` must be >= 1 (got {jobs})")
        self.jobs = jobs

    def map(self, specs: Iterable[RunSpec], out_dir: str, config: dict,
            tensorboard: bool = False) -> Iterator[dict]:
        if self.jobs == 1:
            for spec in specs:
                yield run_one(spec, out_dir, config, tensorboard)
            return
        from joblib import Parallel, delayed

        yield from Parallel(n_jobs=self.jobs, backend="loky", return_as="generator_unordered")(
            delayed(run_one)(spec, out_dir, config, tensorboard) for spec in specs)


def check_backend(backend, jobs: int) -> None:
    """Refuse a job count below 1, or a backend name not in ``BACKENDS`` (a backend object is its own
    business): called before a sweep writes anything."""
    if jobs < 1:
        raise SkyharvestError(f"`jobs` must be >= 1 (got {jobs})")
    if isinstance(backend, str) and backend not in BACKENDS:
        raise SkyharvestError(f"`backend` must be {' or '.join(BACKENDS)} (got {backend!r})")


def make_backend(name: str, jobs: int = 1, ray_address: str | None = None) -> Backend:
    """The backend called ``name`` (one of ``BACKENDS``) with ``jobs`` parallel runs."""
    check_backend(name, jobs)
    return LocalBackend(jobs) if name == "local" else RayBackend(jobs, ray_address)
