"""The Ray backend on a real (local) Ray cluster against the local backend, on the same runs.

    .venv/bin/python benchmarks/ray_cluster.py [--job reproduce] [--job generalization] [--job sweep]
        [--quick] [--order local,ray|ray,local] [--n 30] [--seeds 3] [--gen-args "--dqn-scenarios 0"] [--sweep-methods model-aided-dp
        --sweep-seeds 2 --sweep-episodes 1] [--keep DIR] [--results benchmarks/results/ray_cluster.json]

The cluster is started as a cluster is: ``ray start --head --num-cpus 1 --port P`` and a second node
``ray start --address 127.0.0.1:P --num-cpus 1`` (two raylets, one CPU each, on this machine; Ray allows
several nodes per host: each gets its own node id and ports, and they share the head's temp dir). Each node
is started with ``--block`` in its own process session, so that this script owns it by process id: it is
stopped in a ``finally`` (also on an error, Ctrl-C or SIGTERM) by signalling those sessions, never with
``ray stop``, which would stop every Ray on the machine. Once the cluster shows 2 CPUs on 2 alive nodes,
each job runs unchanged as a user runs it, once with ``--backend ray --ray-address 127.0.0.1:P`` and once
with ``--backend local --jobs 2``, into separate folders:

* ``reproduce``: ``skyharvest reproduce [--quick]``;
* ``generalization``: ``benchmarks/generalization.py --n N --seeds S`` plus ``--gen-args`` (its result file
  and figure go into the job's folder, not over the committed ones). Its localization study runs in a
  local joblib pool under both backends (the benchmark sends only its sweeps to Ray);
* ``sweep``: ``skyharvest sweep paper`` with ``--sweep-*`` (the smallest check).

Per job: each backend's wall time (process start to exit: imports, Ray connection, runs, report) and
whether every run's record is the same (``runs/<id>.json`` of every sweep folder; timing keys such as
``seconds`` dropped, each side's folder written as ``<OUT>``): ``curves_identical`` compares the optimum
and the curves (scores, actions, ...), ``records_identical`` everything else too. Writes
``benchmarks/results/ray_cluster.json`` atomically; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
import harness  # noqa: E402 (the benchmarks' shared harness, beside this file)

BIN = Path(sys.executable).parent
RAY, SKYHARVEST = str(BIN / "ray"), str(BIN / "skyharvest")
JOBS = ("reproduce", "generalization", "sweep")
TIMING_KEYS = frozenset({"seconds", "cpu_seconds", "wall_seconds", "elapsed_s", "created"})
PROBE = ("import json, ray; ray.init(address={addr!r}, log_to_driver=False); "
         "print(json.dumps({{'cpus': ray.cluster_resources().get('CPU', 0), "
         "'nodes': sum(1 for n in ray.nodes() if n['Alive'])}}))")


def free_port() -> int:
    """A TCP port free now on this host (the OS's pick)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalCluster:
    """``nodes`` Ray nodes of ``cpus`` CPUs each on this machine, started with ``ray start`` and stopped by
    process id (each node's ``ray start --block`` leads its own session; its daemons share its fate)."""

    def __init__(self, log_dir: Path, nodes: int = 2, cpus: int = 1, timeout: float = 120.0):
        if nodes < 1 or cpus < 1:
            raise ValueError(f"`nodes` and `cpus` must be >= 1 (got {nodes}, {cpus})")
        self.log_dir, self.nodes, self.cpus, self.timeout = Path(log_dir), nodes, cpus, timeout
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        # A short private temp dir: Ray's unix socket paths must stay under ~107 characters.
        self.temp_dir = tempfile.mkdtemp(prefix="shray-", dir="/tmp")
        self.procs: list[subprocess.Popen] = []
        self.resources: dict = {}

    def _start_node(self, i: int) -> None:
        where = ["--head", "--port", str(self.port)] if i == 0 else ["--address", self.address]
        if i == 0:
            where += ["--include-dashboard", "false"]
        cmd = [RAY, "start", *where, "--num-cpus", str(self.cpus), "--node-ip-address", "127.0.0.1",
               "--temp-dir", self.temp_dir, "--dashboard-agent-listen-port", str(free_port()),
               "--disable-usage-stats", "--block"]
        log = open(self.log_dir / f"ray-node{i}.log", "w")
        self.procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        self._wait(lambda: "Ray runtime started" in (self.log_dir / f"ray-node{i}.log").read_text(),
                   f"node {i} to start (see {log.name})")

    def _wait(self, ready, what: str) -> None:
        end = time.monotonic() + self.timeout
        while not ready():
            if any(p.poll() is not None for p in self.procs):
                raise RuntimeError(f"a Ray node exited while waiting for {what}")
            if time.monotonic() > end:
                raise TimeoutError(f"waited {self.timeout:.0f} s for {what}")
            time.sleep(0.5)

    def probe(self) -> dict:
        """The cluster's CPUs and alive nodes, as a driver connecting to ``address`` sees them."""
        out = subprocess.run([sys.executable, "-c", PROBE.format(addr=self.address)], capture_output=True,
                             text=True, timeout=60)
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if out.returncode == 0 and lines else {"cpus": 0, "nodes": 0}

    def __enter__(self) -> "LocalCluster":
        try:
            for i in range(self.nodes):
                self._start_node(i)
            want = {"cpus": float(self.nodes * self.cpus), "nodes": self.nodes}

            def ready() -> bool:
                self.resources = self.probe()
                return self.resources.get("cpus") == want["cpus"] and self.resources.get("nodes") == want["nodes"]

            self._wait(ready, f"the cluster to show {want['cpus']:g} CPUs on {self.nodes} nodes")
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def stop(self) -> None:
        """SIGTERM each node's session (workers first), then SIGKILL whatever is left after 10 s (a node
        drains for up to 30 s on SIGTERM; nothing of ours runs on it by now). Ray's task workers lead their
        own process groups; they exit with their raylet."""
        for p in reversed(self.procs):
            _signal_group(p, signal.SIGTERM)
        end = time.monotonic() + 10.0
        for p in reversed(self.procs):
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            _signal_group(p, signal.SIGKILL)  # the session's leftovers (its raylet, workers, gcs)
            p.wait()
        self.procs.clear()
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)  # start_new_session: the group id is the leader's pid
    except (ProcessLookupError, PermissionError):
        pass


def _raise_on_sigterm(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")  # so that the cluster's `finally` runs


# ---- the jobs ------------------------------------------------------------------------------------
def job_command(job: str, backend: str, out: Path, address: str | None, args) -> list[str]:
    """The job's command line, as a user types it, on ``backend`` ("ray" at ``address``, or "local")."""
    where = ["--backend", "ray", "--ray-address", address] if backend == "ray" else ["--backend", "local"]
    if job == "reproduce":
        return [SKYHARVEST, "reproduce", *(["--quick"] if args.quick else []), "--out", str(out), "--jobs", "2",
                *where, "--quiet"]
    if job == "generalization":
        return [sys.executable, str(HERE / "generalization.py"), "--n", str(args.n), "--seeds", str(args.seeds),
                *shlex.split(args.gen_args), "--jobs", "2", "--out", str(out), "--results",
                str(out / "generalization.json"), "--figure", str(out / "generalization.png"), *where]
    if job == "sweep":
        return [SKYHARVEST, "sweep", "paper", "--methods", args.sweep_methods, "--seeds", str(args.sweep_seeds),
                "--real-episodes", str(args.sweep_episodes), "--out", str(out), "--jobs", "2", *where, "--quiet"]
    raise ValueError(f"`job` must be one of {', '.join(JOBS)} (got {job!r})")


def timed(cmd: list[str], log: Path) -> dict:
    """Run ``cmd`` to its end (stdout and stderr into ``log``); its wall time and exit code."""
    t = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT).returncode
    return {"command": shlex.join(cmd), "wall_s": time.perf_counter() - t, "returncode": rc, "log": str(log)}


# ---- comparing the runs --------------------------------------------------------------------------
def normalized(obj, out: str):
    """``obj`` without timing keys (anywhere), with the run's own folder written as ``<OUT>``."""
    if isinstance(obj, dict):
        return {k: normalized(v, out) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [normalized(v, out) for v in obj]
    if isinstance(obj, str):
        return obj.replace(out, "<OUT>")
    return obj


def run_records(out: Path) -> dict[str, dict]:
    """Every finished run under ``out`` (``<sweep>/runs/<id>.json``, failures not), keyed by relative path."""
    return {str(p.relative_to(out)): json.loads(p.read_text())
            for p in sorted(out.rglob("runs/*.json")) if not p.name.endswith(".error.json")}


def compare_runs(a_out: Path, b_out: Path) -> dict:
    """Whether the two folders hold the same runs with the same curves (and the same records)."""
    a, b = run_records(a_out), run_records(b_out)
    common = sorted(set(a) & set(b))
    curve_diff, record_diff = [], []
    for key in common:
        ra, rb = normalized(a[key], str(a_out.resolve())), normalized(b[key], str(b_out.resolve()))
        if (ra.get("optimum"), ra.get("curve")) != (rb.get("optimum"), rb.get("curve")):
            curve_diff.append(key)
        if ra != rb:
            record_diff.append({"run": key, "keys": sorted(k for k in set(ra) | set(rb) if ra.get(k) != rb.get(k))})
    failed = {s: len(list(o.rglob("runs/*.error.json"))) for s, o in (("local", a_out), ("ray", b_out))}
    return {"runs_local": len(a), "runs_ray": len(b), "only_local": sorted(set(a) - set(b)),
            "only_ray": sorted(set(b) - set(a)), "failed": failed,
            "curves_identical": bool(common) and set(a) == set(b) and not curve_diff,
            "records_identical": bool(common) and set(a) == set(b) and not record_diff,
            "curves_differ": curve_diff, "records_differ": record_diff}


def run_job(job: str, cluster: LocalCluster, base: Path, args) -> dict:
    row = {"job": job}
    for backend in args.order.split(","):
        out = base / job / backend
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = job_command(job, backend, out, cluster.address, args)
        print(f"{job} / {backend}: {shlex.join(cmd)}", flush=True)
        row[backend] = timed(cmd, base / job / f"{backend}.log")
        print(f"  {row[backend]['wall_s']:.1f} s, exit {row[backend]['returncode']}", flush=True)
    row["comparison"] = compare_runs(base / job / "local", base / job / "ray")
    row["ray_over_local"] = row["ray"]["wall_s"] / row["local"]["wall_s"]
    c = row["comparison"]
    print(f"  {c['runs_local']} / {c['runs_ray']} runs; curves identical: {c['curves_identical']}, "
          f"records identical: {c['records_identical']}", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--job", action="append", choices=JOBS, help="repeatable (default: reproduce, generalization)")
    ap.add_argument("--quick", action="store_true", help="reproduce --quick")
    ap.add_argument("--n", type=int, default=30, help="generalization: suite size")
    ap.add_argument("--seeds", type=int, default=3, help="generalization: seeds")
    ap.add_argument("--gen-args", default="", help="more generalization.py options, e.g. '--dqn-scenarios 0'")
    ap.add_argument("--sweep-methods", default="model-aided-dp")
    ap.add_argument("--sweep-seeds", type=int, default=2)
    ap.add_argument("--sweep-episodes", type=int, default=1)
    ap.add_argument("--order", choices=["local,ray", "ray,local"], default="local,ray",
                    help="which backend runs each job first (the first may pay cold caches)")
    ap.add_argument("--keep", type=Path, help="folder for the runs and logs (default: a temporary one, removed)")
    ap.add_argument("--results", type=Path, default=harness.RESULTS / "ray_cluster.json")
    args = ap.parse_args(argv)
    jobs = args.job or ["reproduce", "generalization"]
    for name, v in (("--n", args.n), ("--seeds", args.seeds), ("--sweep-seeds", args.sweep_seeds),
                    ("--sweep-episodes", args.sweep_episodes)):
        if v < 1:
            ap.error(f"{name}: must be >= 1 (got {v})")

    signal.signal(signal.SIGTERM, _raise_on_sigterm)
    tmp = None if args.keep else tempfile.TemporaryDirectory(prefix="ray-cluster-bench-")
    base = (args.keep or Path(tmp.name)).resolve()
    base.mkdir(parents=True, exist_ok=True)
    try:
        t = time.perf_counter()
        with LocalCluster(base) as cluster:
            start_s = time.perf_counter() - t
            print(f"cluster {cluster.address}: {cluster.resources} after {start_s:.1f} s", flush=True)
            rows = [run_job(job, cluster, base, args) for job in jobs]
        result = {**harness.header("ray_cluster", argv), "cpus": os.cpu_count(),
                  "cluster": {"nodes": cluster.nodes, "cpus_per_node": cluster.cpus, "seen": cluster.resources,
                              "start_s": start_s, "how": "ray start --head + ray start --address, one host"},
                  "local": "--backend local --jobs 2", "order": args.order,
                  "settings": {"quick": args.quick, "n": args.n, "seeds": args.seeds, "gen_args": args.gen_args,
                               "sweep": [args.sweep_methods, args.sweep_seeds, args.sweep_episodes]},
                  "jobs": rows}
        harness.write_json(args.results, result, overwrite=True)
        print(f"results {args.results}")
        return 0 if all(r[b]["returncode"] == 0 for r in rows for b in ("local", "ray")) else 1
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
