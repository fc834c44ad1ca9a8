"""The benchmarks' shared harness: one result header, atomic result files, quantiles, fresh-process timing.

Every script in ``benchmarks/`` imports this file (it sits beside them, so ``import harness`` works when a
script is run as ``python benchmarks/<script>.py``) instead of keeping its own copy of these helpers:

- ``header(name, argv)``: the keys every result file starts with: ``benchmark``, ``created`` (UTC, ISO
  8601), ``command`` (the command line), ``machine`` (CPU count and model, RAM, platform, host, load
  average) and ``versions`` (Python, numpy, torch, skyharvest, the git commit and whether the tree had
  uncommitted changes). Read from package metadata: nothing heavy (torch) is imported for it.
- ``write_json`` / ``write_csv`` / ``write_text`` / ``write_file``: atomic (a temporary file beside the
  target, then a rename: a reader sees the old file or the whole new one) through ``skyharvest._io``, and
  they refuse to replace an existing file (``FileExistsError``) unless called with ``overwrite=True``.
  The files are made world-readable (0644), as a plain ``open`` would.
- ``quantiles(values, stats)``: min / median / pNN / max / mean / n of the non-None values.
- ``run_fresh(cmd)`` / ``run_python(code, *args)``: a command in a new process (a new interpreter for
  ``run_python``): wall time, the child's own peak resident memory (``os.wait4``), exit code and output.
- ``RESULTS``: ``benchmarks/results/``, where every result file goes.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

HEADER_KEYS = ("benchmark", "created", "command", "machine", "versions")


# ---------------------------------------------------------------------------------------------------
# The result header.
# ---------------------------------------------------------------------------------------------------
def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second (``2026-12-17T08:00:00+00:00``)."""
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip() or None
    except OSError:
        pass
    if sys.platform == "darwin":
        try:
            out = subprocess.run(["sysctl", "-n", "machdep.cpu.brand_string"], capture_output=True, text=True,
                                 timeout=5)
            if out.returncode == 0 and out.stdout.strip():
                return out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return platform.processor() or platform.machine() or None


def _ram_bytes() -> int | None:
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


def machine(**extra) -> dict:
    """CPU count and model, RAM, platform, host name and load average (``extra`` keys are added last)."""
    ram = _ram_bytes()
    out = {
        "cpus": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "ram_bytes": ram,
        "ram_gb": None if ram is None else round(ram / 2**30, 1),
        "platform": platform.platform(),
        "hostname": platform.node(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    out.update(extra)
    return out


def _dist_version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def versions(**extra) -> dict:
    """Python, numpy, torch and skyharvest versions, the git commit (``git_dirty``: uncommitted changes to
    tracked files at the time); a package that is not installed is None."""
    sky = _dist_version("skyharvest")
    if sky is None and "skyharvest" in sys.modules:
        sky = getattr(sys.modules["skyharvest"], "__version__", None)
    status = _git("status", "--porcelain", "--untracked-files=no")
    out = {
        "python": platform.python_version(),
        "numpy": _dist_version("numpy"),
        "torch": _dist_version("torch"),
        "skyharvest": sky,
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
    }
    out.update(extra)
    return out


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command as typed: ``sys.argv``, or the script name and ``argv`` when main() was given them."""
    words = list(sys.argv) if argv is None else [sys.argv[0] if sys.argv and sys.argv[0] else "?", *argv]
    return shlex.join(["python", *map(str, words)])


def header(benchmark: str, argv: Sequence[str] | None = None, *, machine_extra: Mapping | None = None,
           versions_extra: Mapping | None = None) -> dict:
    """The common keys of every result file (``HEADER_KEYS``); a script adds its own after them."""
    return {
        "benchmark": benchmark,
        "created": utc_now(),
        "command": command_line(argv),
        "machine": machine(**dict(machine_extra or {})),
        "versions": versions(**dict(versions_extra or {})),
    }


# ---------------------------------------------------------------------------------------------------
# Atomic result files.
# ---------------------------------------------------------------------------------------------------
def write_file(path: str | os.PathLike, write: Callable[[Path], None], *, overwrite: bool = False) -> Path:
    """``write(tmp)`` on a temporary file beside ``path``, then renamed into place (``skyharvest._io``).
    An existing ``path`` is a ``FileExistsError`` unless ``overwrite``."""
    from skyharvest._io import atomic_write

    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists (refusing to overwrite it; pass overwrite=True)")

    def _write(tmp: Path) -> None:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes the temporary file private

    return atomic_write(path, _write, overwrite=overwrite)


def write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    return write_file(path, lambda p: p.write_text(text), overwrite=overwrite)


def write_json(path: str | os.PathLike, obj: Any, *, overwrite: bool = False) -> Path:
    """``obj`` as indented JSON (as ``json.dumps`` writes it: a NaN or an infinity as ``NaN`` / ``Infinity``)."""
    text = json.dumps(obj, indent=1) + "\n"
    return write_text(path, text, overwrite=overwrite)


def write_csv(path: str | os.PathLike, rows: Iterable[Mapping] | Iterable[Sequence], *,
              fieldnames: Sequence[str] | None = None, overwrite: bool = False) -> Path:
    """Rows of dicts (columns: ``fieldnames``, else the keys in first-seen order) or of sequences (with
    ``fieldnames`` as the header line, if given)."""
    rows = list(rows)
    buf = io.StringIO()
    if rows and isinstance(rows[0], Mapping):
        names = list(fieldnames) if fieldnames else list(dict.fromkeys(k for r in rows for k in r))
        w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    else:
        w = csv.writer(buf, lineterminator="\n")
        if fieldnames:
            w.writerow(fieldnames)
        w.writerows(rows)
    return write_text(path, buf.getvalue(), overwrite=overwrite)


# ---------------------------------------------------------------------------------------------------
# Quantiles.
# ---------------------------------------------------------------------------------------------------
def quantiles(values: Iterable, stats: Sequence[str] = ("min", "median", "p90", "max")) -> dict:
    """``stats`` of the values that are not None: ``min``, ``max``, ``mean``, ``median``, ``n`` and ``pNN``
    (the NN-th percentile, numpy's default linear interpolation). No values: an empty dict."""
    import numpy as np

    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {}
    out = {}
    for s in stats:
        if s == "n":
            out[s] = int(len(v))
        elif s in ("min", "max", "mean", "median"):
            out[s] = float(getattr(np, s)(v))
        elif s.startswith("p") and s[1:].replace(".", "", 1).isdigit() and 0 <= float(s[1:]) <= 100:
            out[s] = float(np.quantile(v, float(s[1:]) / 100))
        else:
            raise ValueError(f"quantiles: unknown statistic {s!r} (min, max, mean, median, n or pNN)")
    return out


# ---------------------------------------------------------------------------------------------------
# Fresh-process timing.
# ---------------------------------------------------------------------------------------------------
@dataclass
class FreshRun:
    """One command run in a new process."""

    command: list[str]
    returncode: int
    wall_s: float  # from just before the process is started to its exit
    peak_rss_mb: float | None  # the child's own peak resident set (ru_maxrss of os.wait4), MiB
    cpu_s: float | None  # user + system CPU seconds of the child
    stdout: str
    stderr: str
    timed_out: bool = False

    def json(self) -> Any:
        """The last stdout line parsed as JSON (how the timed children report their own numbers)."""
        lines = self.stdout.strip().splitlines()
        if not lines:
            raise ValueError(f"{shlex.join(self.command)[:80]}: no output")
        return json.loads(lines[-1])

    def record(self) -> dict:
        """The measurements, for a result file (no output)."""
        d = asdict(self)
        for k in ("stdout", "stderr", "command"):
            d.pop(k)
        return d


# The process that starts the timed command. Linux counts, in an exec'd process's ru_maxrss, the memory of
# the image it replaced: a child spawned straight from a big benchmark process would report at least that
# process's size. So a bare interpreter (a few MiB, ``-S -E``: no site, no environment) forks the command
# and reports the wall time and os.wait4 figures of that grandchild alone, as one JSON line in a file.
_LAUNCHER = """
import json, os, sys, time
report, cmd = sys.argv[1], sys.argv[2:]
t = time.perf_counter()
try:
    pid = os.fork()
except OSError as exc:
    sys.stderr.write(f"harness: cannot start {cmd[0]}: {exc}\\n")
    sys.exit(127)
if pid == 0:
    try:
        os.execvp(cmd[0], cmd)
    except OSError as exc:
        sys.stderr.write(f"harness: cannot run {cmd[0]}: {exc}\\n")
    os._exit(127)
_, status, ru = os.wait4(pid, 0)
wall = time.perf_counter() - t
with open(report, "w") as fh:
    json.dump({"wall_s": wall, "status": status, "maxrss": ru.ru_maxrss, "cpu_s": ru.ru_utime + ru.ru_stime}, fh)
sys.exit(0)
"""


def run_fresh(cmd: Sequence[str], *, env: Mapping[str, str] | None = None, cwd: str | os.PathLike | None = None,
              timeout: float | None = None, check: bool = False) -> FreshRun:
    """Run ``cmd`` in a new process: its wall time, peak RSS and CPU time (``os.wait4`` of that process
    alone, measured by a small launcher; RSS never below the launcher's few MiB), exit code and output.
    ``timeout`` (s) kills it (``timed_out``); ``check`` raises ``subprocess.CalledProcessError`` on a
    non-zero exit. Without ``os.fork`` (Windows) only the wall time is measured, around the whole run."""
    cmd = [str(c) for c in cmd]
    with tempfile.TemporaryDirectory(prefix="harness-") as tmp, \
            open(Path(tmp) / "out", "w+") as out, open(Path(tmp) / "err", "w+") as err:
        report = Path(tmp) / "report.json"
        launch = [sys.executable, "-S", "-E", "-c", _LAUNCHER, str(report), *cmd] if hasattr(os, "fork") else cmd
        t = time.perf_counter()
        proc = subprocess.Popen(launch, stdout=out, stderr=err, stdin=subprocess.DEVNULL, cwd=cwd,
                                env=None if env is None else dict(env), start_new_session=hasattr(os, "killpg"))
        timed_out = False
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            try:
                os.killpg(proc.pid, 9) if hasattr(os, "killpg") else proc.kill()  # the launcher and the command
            except ProcessLookupError:
                pass
            proc.wait()
        wall = time.perf_counter() - t
        returncode, peak, cpu = proc.returncode, None, None
        if report.is_file():
            r = json.loads(report.read_text())
            wall, cpu = r["wall_s"], r["cpu_s"]
            returncode = os.waitstatus_to_exitcode(r["status"])
            scale = 1.0 if sys.platform == "darwin" else 1024.0  # ru_maxrss: bytes on macOS, KiB elsewhere
            peak = r["maxrss"] * scale / 2**20
        out.seek(0)
        err.seek(0)
        run = FreshRun(cmd, returncode, wall, peak, cpu, out.read(), err.read(), timed_out)
    if check and run.returncode != 0:
        raise subprocess.CalledProcessError(run.returncode, cmd, run.stdout, run.stderr)
    return run


def run_python(code: str, *args: str, env: Mapping[str, str] | None = None, **kw) -> FreshRun:
    """``code`` in a new interpreter (this one's executable), ``args`` as its ``sys.argv[1:]``."""
    return run_fresh([sys.executable, "-c", code, *map(str, args)], env=env, **kw)
