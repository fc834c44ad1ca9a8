"""A seeded mutation sample drawn from every module of the package: does the test suite see each one?

    python tools/mutation_sample.py [--per-module N] [--seed S] [--only MOD ...] [--jobs J] [--out FILE]
    (or: make mutation-sample)

Each mutant is one small change of one expression, found by walking the module's syntax tree: a comparison
flipped (``<`` to ``<=``, ``==`` to ``!=``, ...), an arithmetic operator swapped (``+``/``-``, ``*``/``/``,
``//`` to ``/``), ``and``/``or`` swapped, a ``not`` dropped, a number changed (0 to 1, n to n + 1, x to
2x), a boolean flipped, a returned value replaced by ``None``. Strings, docstrings, annotations and the
arguments of ``raise`` are left alone (changing an error message is not a bug a test should catch).
From each module ``--per-module`` mutants are drawn with ``random.Random(seed)``, so the sample covers
every module and is the same on every machine; a module with fewer sites gives all it has.

A mutant runs in a scratch copy of the project (the files git tracks, and new ones it does not ignore), one copy
per job, changed and restored in place, with ``pytest -x`` over the tests that run its line: ``--build-map``
runs the suite once under coverage with per-test contexts (pytest-cov, ``--cov-context=test``) and stores,
for every line of the package, the tests that executed it (coverage does not see inside numba-compiled
functions: their mutants run the test files that import the module, ``test_files``, plus the table
``EXTRA``), fastest first. It is *killed* when a test fails or the run exceeds its
time limit (a mutant that hangs is a caught one), *survived* when they pass. The verdicts, per module and in
all, go to benchmarks/results/mutation_sample.json with the benchmarks' common header. A test tool, not a
benchmark: nothing in it is timed against a target.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import harness  # noqa: E402 (the benchmarks' shared harness: result header, atomic writes)

PKG = ROOT / "src" / "skyharvest"
# Modules whose tests reach them only through other modules (no test file imports them by name).
EXTRA = {
    "_llvm": ["tests/test_raytracing.py"],
    "_strict": ["tests/test_settings.py"],
    "_io": ["tests/test_sweep_failures.py", "tests/test_settings.py"],
    "errors": ["tests/test_cli.py"],
    "limits": ["tests/test_limits.py"],
    "__init__": ["tests/test_api.py", "tests/test_env.py"],
    "npz_archive": ["tests/test_learn_log.py", "tests/test_readback_data.py"],
    "learned_channel": ["tests/test_learn_channel.py"],
}
SKIP_TESTS = ("tests/test_imports.py",)  # static checks of the source tree: not a test of behaviour
# Mutants that change nothing a program can observe, each with the reason (reviewed by hand); they are
# reported as "equivalent", apart from the score's denominator in score_without_equivalent.
EQUIVALENT: dict[str, str] = {
    "geometry.py:74:18 compare ' < ' -> ' <= '":
        "at the final return t_enter < t_leave always holds: it starts 0 < 1, only an axis that updates them "
        "can change it, and each such axis returns False when t_enter >= t_leave (NaN leaves both unchanged).",
    "agents/buffers.py:24:51 number '1' -> '2'":
        "numpy's reshape takes any negative size as the one inferred dimension: reshape(-2, n) gives the same "
        "array, and the same ValueError text, as reshape(-1, n) for every input (checked on numpy 2.4).",
    "agents/tracking.py:56:86 number '1' -> '2'":
        "the line number only goes into the `where` text of check_event, whose every failure (SkyharvestError, "
        "ValueError, RecursionError) is caught and the line dropped: the number never leaves the loop.",
    "learn/link_class.py:126:24 number '0' -> '1'":
        'has only selects the cells whose field is divided by their degree; the mutant leaves out the cells '
        'of degree exactly 1, and x / 1.0 is x in IEEE arithmetic, so every field value, and the posterior, '
        'is bit for bit the same (degree-0 cells are left out by both).',
    "learn/localize.py:330:48 compare ' < ' -> ' <= '":
        "the swarm's particle 0 is the zoomed start s itself (feasible, so clip and project leave it "
        'unchanged), the kernel scores each candidate independently so pso sees exactly f(s) = best_f, and '
        'pso moves its best only on a strict improvement (argmin takes the first of equals): res.f == best_f '
        'therefore implies res.x is s, and both branches pick the same point and value (NaN and inf cases '
        'included).',
    "learn/posterior.py:53:34 arith ' / ' -> ' * '":
        'every sub-cell weight is scaled by the same factor split**4 and radius() only compares the '
        'cumulative mass with probability times the total mass, so the returned distance is unchanged; with a '
        'power-of-two split (the default 4, the only value any caller passes) the scaling is exact in binary '
        'floating point, so even the rounding of the cumulative sums is identical, bit for bit.',
    "learn/posterior.py:149:67 number '2.0' -> '4.0'":
        'log((4h)^2) = log((2h)^2) + log 4 for every cell, so the mutant subtracts the same constant 2 T log '
        '4 from every value and posterior_weights, which subtracts the minimum before exp and normalises, '
        'gives the same weights; the only difference is floating-point rounding of log (about 1e-16 '
        'relative), which no test with a tolerance can see (equivalent up to rounding, not bit for bit).',
    "raytracing.py:342:73 number '1' -> '2'":
        "numpy's reshape takes any negative size as the one inferred dimension: np.asarray(...).reshape(-2, "
        '3) gives the same array, and the same ValueError text, as reshape(-1, 3) for every input (checked on '
        'numpy 2.4.6, no warning).',
}
COMPARE = {ast.Lt: "<=", ast.LtE: "<", ast.Gt: ">=", ast.GtE: ">", ast.Eq: "!=", ast.NotEq: "==",
           ast.Is: "is not", ast.IsNot: "is", ast.In: "not in", ast.NotIn: "in"}
COMPARE_TEXT = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=",
                ast.Is: "is", ast.IsNot: "is not", ast.In: "in", ast.NotIn: "not in"}
BINARY = {ast.Add: ("+", "-"), ast.Sub: ("-", "+"), ast.Mult: ("*", "/"), ast.Div: ("/", "*"),
          ast.FloorDiv: ("//", "/"), ast.Mod: ("%", "//"), ast.Pow: ("**", "*")}


@dataclass(frozen=True)
class Mutant:
    module: str  # path relative to src/skyharvest, e.g. "learn/log.py"
    line: int
    col: int
    end_line: int
    end_col: int
    old: str
    new: str
    kind: str

    @property
    def name(self) -> str:
        return f"{self.module}:{self.line}:{self.col} {self.kind} {self.old!r} -> {self.new!r}"


def _segment(lines: list[bytes], a: tuple[int, int], b: tuple[int, int]) -> str:
    """The source between two (line, column) positions; ``ast`` columns count UTF-8 bytes."""
    (l1, c1), (l2, c2) = a, b
    if l1 == l2:
        return lines[l1 - 1][c1:c2].decode()
    return b"\n".join([lines[l1 - 1][c1:], *lines[l1:l2 - 1], lines[l2 - 1][:c2]]).decode()


def _protected(tree: ast.AST) -> set[int]:
    """ids of nodes not to mutate: raise arguments, annotations, docstrings, f-strings, decorators."""
    out: set[int] = set()

    def mark(node):
        for n in ast.walk(node):
            out.add(id(n))

    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and node.exc is not None:
            mark(node.exc)
        elif isinstance(node, (ast.AnnAssign, ast.arg)) and getattr(node, "annotation", None) is not None:
            mark(node.annotation)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            if node.returns is not None:
                mark(node.returns)
            for d in node.decorator_list:
                mark(d)
        elif isinstance(node, ast.JoinedStr):
            mark(node)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in (
                "warn", "debug", "info", "warning", "set_description", "set_postfix", "write"):
            mark(node)
        elif isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            mark(node)
    return out


def mutants_of(module: str, text: str | None = None) -> list[Mutant]:
    """Every mutant of ``module`` (its source, or ``text``), in source order."""
    text = (PKG / module).read_text() if text is None else text
    lines = text.encode().splitlines()
    tree = ast.parse(text)
    skip = _protected(tree)
    out: list[Mutant] = []

    def add(a, b, new, kind):
        old = _segment(lines, a, b)
        if old != new:
            out.append(Mutant(module, a[0], a[1], b[0], b[1], old, new, kind))

    def gap_op(left: ast.AST, right: ast.AST, op_text: str, new_text: str, kind: str):
        """Replace the operator written between two operands (searched in the text between them)."""
        a = (left.end_lineno, left.end_col_offset)
        b = (right.lineno, right.col_offset)
        gap = _segment(lines, a, b)
        pattern = r"(?<![<>=!*/])" + re.escape(op_text) + r"(?![<>=*/])" if op_text.isascii() and not op_text.isalpha() \
            else r"\b" + re.escape(op_text) + r"\b"
        m = re.search(pattern, gap)
        if m is None or "#" in gap[:m.start()]:
            return
        add(a, b, gap[:m.start()] + new_text + gap[m.end():], kind)

    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Compare):
            left = node.left
            for op, right in zip(node.ops, node.comparators):
                if type(op) in COMPARE:
                    gap_op(left, right, COMPARE_TEXT[type(op)], COMPARE[type(op)], "compare")
                left = right
        elif isinstance(node, ast.BinOp) and type(node.op) in BINARY:
            old, new = BINARY[type(node.op)]
            gap_op(node.left, node.right, old, new, "arith")
        elif isinstance(node, ast.BoolOp) and len(node.values) == 2:
            old, new = ("and", "or") if isinstance(node.op, ast.And) else ("or", "and")
            gap_op(node.values[0], node.values[1], old, new, "logic")
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            add((node.lineno, node.col_offset), (node.end_lineno, node.end_col_offset),
                _segment(lines, (node.operand.lineno, node.operand.col_offset),
                         (node.operand.end_lineno, node.operand.end_col_offset)), "not")
        elif isinstance(node, ast.Constant) and type(node.value) in (int, float, bool):
            a, b = (node.lineno, node.col_offset), (node.end_lineno, node.end_col_offset)
            v = node.value
            if isinstance(v, bool):
                new = "False" if v else "True"
            elif isinstance(v, int):
                new = "1" if v == 0 else str(v + 1)
            else:
                new = "1.0" if v == 0 else repr(v * 2)
            add(a, b, new, "number")
        elif isinstance(node, ast.Return) and node.value is not None and not (
                isinstance(node.value, ast.Constant) and node.value.value is None):
            add((node.value.lineno, node.value.col_offset), (node.value.end_lineno, node.value.end_col_offset),
                "None", "return")
    # one mutant per site and text; drop those that no longer parse
    seen, good = set(), []
    for m in out:
        key = (m.line, m.col, m.end_line, m.end_col, m.new)
        if key in seen:
            continue
        seen.add(key)
        try:
            ast.parse(apply(text, m))
        except SyntaxError:
            continue
        good.append(m)
    return sorted(good, key=lambda m: (m.line, m.col, m.kind, m.new))


def apply(text: str, m: Mutant) -> str:
    data = text.encode()
    starts = [0]
    for ln in data.splitlines(keepends=True):
        starts.append(starts[-1] + len(ln))
    a = starts[m.line - 1] + m.col
    b = starts[m.end_line - 1] + m.end_col
    assert data[a:b].decode() == m.old, (m, data[a:b])
    return (data[:a] + m.new.encode() + data[b:]).decode()


def modules() -> list[str]:
    return sorted(str(p.relative_to(PKG)) for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_files(module: str) -> list[str]:
    """The test files that import ``module`` (by its dotted name, or a ``from package import name``)."""
    dotted = "skyharvest." + module[:-3].replace("/", ".")
    parent, _, name = dotted.rpartition(".")
    if name == "__init__":
        dotted, (parent, _, name) = parent, parent.rpartition(".")
    pats = [re.compile(rf"\b{re.escape(dotted)}\b"),
            re.compile(rf"from {re.escape(parent)} import [^\n]*\b{re.escape(name)}\b"),
            re.compile(rf"from {re.escape(parent)} import \([^)]*\b{re.escape(name)}\b", re.S)]
    hits = []
    for t in sorted((ROOT / "tests").glob("test_*.py")):
        rel = f"tests/{t.name}"
        if rel in SKIP_TESTS:
            continue
        src = t.read_text()
        if any(p.search(src) for p in pats):
            hits.append(rel)
    stem = Path(module).stem
    hits += [t for t in EXTRA.get(stem, []) if (ROOT / t).exists() and t not in hits]
    return hits


MAP = ROOT / "benchmarks" / "results" / ".mutation_coverage_map.json"


def build_map(path: Path, jobs: int) -> None:
    """Run the suite once under coverage with per-test contexts; store {module: {line: [test ids]}} and the
    seconds each test took (to run fast tests first)."""
    import coverage

    with tempfile.TemporaryDirectory(prefix="mutmap-") as tmp:
        cov_file, junit = Path(tmp) / ".coverage", Path(tmp) / "junit.xml"
        env = {**os.environ, "COVERAGE_FILE": str(cov_file)}
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", str(jobs),
                        "--dist", "loadfile", "--cov=skyharvest", "--cov-context=test", "--cov-report=",
                        f"--junitxml={junit}", "-W", "ignore"], cwd=ROOT, env=env, check=False)
        data = coverage.CoverageData(basename=str(cov_file))
        data.read()
        lines: dict[str, dict[str, list[str]]] = {}
        for f in data.measured_files():
            fp = Path(f)
            if PKG not in fp.parents and fp.parent != PKG:
                continue
            mod = str(fp.relative_to(PKG))
            by_line = data.contexts_by_lineno(f)
            lines[mod] = {str(ln): sorted({c.split("|")[0].split("[")[0] for c in ctx if c})
                          for ln, ctx in by_line.items() if any(ctx)}
        seconds: dict[str, float] = {}
        import xml.etree.ElementTree as ET

        for case in ET.parse(junit).iter("testcase"):
            cls = case.get("classname", "")
            parts = cls.split(".")
            file = "tests/" + parts[1] + ".py" if len(parts) > 1 else cls
            node = "::".join([file, *parts[2:], case.get("name", "").split("[")[0]])
            seconds[node] = seconds.get(node, 0.0) + float(case.get("time", 0) or 0)
    harness.write_json(path, {"lines": lines, "seconds": seconds}, overwrite=True)


def covering_tests(cmap: dict, m: Mutant) -> list[str]:
    by_line = cmap["lines"].get(m.module, {})
    tests = set()
    for ln in range(m.line, m.end_line + 1):
        tests.update(by_line.get(str(ln), ()))
    tests = {t for t in tests if t.startswith("tests/") and not t.startswith(SKIP_TESTS)}
    sec = cmap["seconds"]
    # The module's own test files first (a module-level line is run by every test: the ones written for
    # the module are the ones that check it), each group fastest first.
    own = set(test_files(m.module))
    return sorted(tests, key=lambda t: (t.split("::")[0] not in own, sec.get(t, 30.0), t))


def _relocate(m: Mutant) -> Mutant:
    """The same mutant in the current source: if lines moved since the sample was drawn, the one with the
    same kind, old and new text nearest the old line (else ``m``, which then reports as stale)."""
    try:
        apply((PKG / m.module).read_text(), m)
        return m
    except AssertionError:
        same = [c for c in mutants_of(m.module) if (c.kind, c.old, c.new) == (m.kind, m.old, m.new)]
        return min(same, key=lambda c: abs(c.line - m.line), default=m)


def _scratch() -> Path:
    """A copy of the project as git sees it (tracked and new, not ignored, files): tests may read the docs,
    the README or the examples, and must find them."""
    root = Path(tempfile.mkdtemp(prefix="mutants-"))
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, root / rel)
    return root


def _failing_on_the_original(tests: set[str]) -> set[str]:
    """Those of ``tests`` that fail in an unmutated scratch copy: a kill by one of them proves nothing."""
    if not tests:
        return set()
    root = _scratch()
    try:
        env = {**os.environ, "PYTHONPATH": str(root / "src"), "OMP_NUM_THREADS": "1"}
        r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore",
                            *sorted(tests)], cwd=root, env=env, capture_output=True, text=True)
        return set(re.findall(r"^(?:FAILED|ERROR) (\S+?)(?: - .*)?$", r.stdout, re.M)) & tests | {
            t for t in tests if f"{t}" in r.stdout and "not found" in r.stdout}
    finally:
        shutil.rmtree(root, ignore_errors=True)


def run_mutant(root: Path, m: Mutant, tests: list[str], limit: float) -> dict:
    path = root / "src" / "skyharvest" / m.module
    original = path.read_text()
    st = path.stat()
    try:
        mutated = apply(original, m)
    except AssertionError:  # the source changed since the sample was drawn (a --recheck after an edit)
        return {**asdict(m), "name": m.name, "verdict": "error", "killed_by": ["(stale: source changed)"],
                "seconds": 0, "tests_run": tests}
    path.write_text(mutated)
    env = {**os.environ, "PYTHONPATH": str(root / "src"), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-W", "ignore",
                            "-m", "not slow and not ray", *tests], cwd=root, env=env, capture_output=True,
                           text=True, timeout=limit)
        verdict = {0: "survived", 1: "killed", 5: "no tests"}.get(r.returncode, "error")
        failed = re.findall(r"^FAILED (\S+)", r.stdout, re.M)[:1]
        if r.returncode in (2, 3, 4) and "not found" not in r.stdout + r.stderr:
            # the tests could not even be collected or pytest stopped on an error: the mutant broke an
            # import or a fixture, which the suite reports loudly (a missing test id is our error instead)
            verdict = "killed"
            tail = (r.stdout.strip() or r.stderr.strip() or "?").splitlines()[-1]
            failed = [f"(exit {r.returncode}: {tail[:100]})"]
    except subprocess.TimeoutExpired:
        verdict, failed = "killed", ["(timeout)"]
    finally:
        path.write_text(original)
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # numba's cache stays valid for the original
    return {**asdict(m), "name": m.name, "verdict": verdict, "killed_by": failed,
            "seconds": round(time.perf_counter() - t0, 1), "tests_run": tests}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-module", type=int, default=3, help="mutants drawn per module (default 3; 0: all, hours)")
    ap.add_argument("--max-tests", type=int, default=40, help="covering tests run per mutant, fastest first")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="modules (paths under src/skyharvest, or substrings of them)")
    ap.add_argument("--jobs", type=int, default=2, help="scratch copies run in parallel (default 2)")
    ap.add_argument("--max-files", type=int, default=4, help="test files run per uncovered mutant, fastest first")
    ap.add_argument("--build-map", action="store_true", help="first run the suite under coverage (the test map)")
    ap.add_argument("--map", type=Path, default=MAP, help="the coverage test map (default %(default)s)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds before a mutant counts as hanging")
    ap.add_argument("--list", action="store_true", help="only list the sample and its test files")
    ap.add_argument("--recheck", type=Path, help="a results file: run again its mutants that were not killed "
                    "(after tests were added), the others keep their verdict")
    ap.add_argument("--with", dest="with_tests", nargs="*", default=[],
                    help="test files run after the covering tests in --recheck (new tests the map has not seen)")
    ap.add_argument("--out", type=Path, default=harness.RESULTS / "mutation_sample.json")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    if args.build_map:
        build_map(args.map, args.jobs)
    cmap = json.loads(args.map.read_text()) if args.map.is_file() else {"lines": {}, "seconds": {}}
    file_seconds: dict[str, float] = {}
    for node, sec in cmap["seconds"].items():
        file_seconds[node.split("::")[0]] = file_seconds.get(node.split("::")[0], 0.0) + sec
    def files_for(mod: str) -> list[str]:
        """Whole test files for a line no test context covers (module level, numba): the table's first."""
        extra = EXTRA.get(Path(mod).stem, [])
        rest = sorted((t for t in test_files(mod) if t not in extra), key=lambda t: (file_seconds.get(t, 60.0), t))
        return [*extra, *rest][:max(args.max_files, len(extra))]

    sample: list[tuple[Mutant, list[str]]] = []
    for mod in modules():
        if args.only and not any(s in mod for s in args.only):
            continue
        ms = mutants_of(mod)
        pick = ms if args.per_module <= 0 or len(ms) <= args.per_module else rng.sample(ms, args.per_module)
        by_file = files_for(mod)
        sample += [(m, covering_tests(cmap, m)[:args.max_tests] or by_file)
                   for m in sorted(pick, key=lambda m: (m.line, m.col))]
    previous: list[dict] = []
    drawn_as: dict[str, str] = {}  # a rechecked mutant's current name -> its name when drawn
    if args.recheck is not None:
        previous = json.loads(args.recheck.read_text())["results"]
        spurious = _failing_on_the_original({r["killed_by"][0] for r in previous
                                             if r["verdict"] == "killed" and r["killed_by"]
                                             and r["killed_by"][0].startswith("tests/")})
        if spurious:
            print(f"{len(spurious)} killing tests fail without any mutant: their kills are run again: "
                  f"{sorted(spurious)}", flush=True)
        sample = []
        for row in previous:
            if row["verdict"] in ("killed", "equivalent") and not (row["killed_by"] and row["killed_by"][0] in spurious):
                continue
            m = _relocate(Mutant(**{k: row[k] for k in Mutant.__dataclass_fields__}))
            drawn_as[m.name] = row["name"]
            tests = list(dict.fromkeys([*(covering_tests(cmap, m)[:args.max_tests] or files_for(m.module)
                                          or row["tests_run"]), *args.with_tests]))
            sample.append((m, tests))
    if args.list:
        for m, tests in sample:
            print(f"{m.name}  [{' '.join(tests) or 'NO TESTS'}]")
        print(f"{len(sample)} mutants from {len({m.module for m, _ in sample})} modules")
        return 0
    roots = [_scratch() for _ in range(max(1, args.jobs))]
    free = list(roots)
    rows: list[dict] = []

    def one(item):
        m, tests = item
        root = free.pop()
        try:
            if not tests:
                return {**asdict(m), "name": m.name, "verdict": "no tests", "killed_by": [], "seconds": 0,
                        "tests_run": []}
            return run_mutant(root, m, tests, args.timeout)
        finally:
            free.append(root)

    try:
        with ThreadPoolExecutor(len(roots)) as pool:
            for row in pool.map(one, sample):
                rows.append(row)
                print(f"{row['verdict'].upper():9s} {row['name']}  ({row['seconds']} s) {row['killed_by']}",
                      flush=True)
    finally:
        for r in roots:
            shutil.rmtree(r, ignore_errors=True)
    if previous:  # a recheck: the mutants killed before keep their verdict, the others take the new one
        again = {drawn_as.get(r["name"], r["name"]): r for r in rows}
        rows = [{**again[r["name"]], "name": r["name"], "pass": 2} if r["name"] in again
                else {**r, "pass": r.get("pass", 1)} for r in previous]
    for r in rows:
        if r["name"] in EQUIVALENT and r["verdict"] != "killed":
            r["verdict"], r["equivalent"] = "equivalent", EQUIVALENT[r["name"]]
    per = {}
    for r in rows:
        d = per.setdefault(r["module"], {"killed": 0, "survived": 0, "equivalent": 0, "no tests": 0, "error": 0})
        d[r["verdict"]] += 1
    killed = sum(r["verdict"] == "killed" for r in rows)
    equivalent = sum(r["verdict"] == "equivalent" for r in rows)
    first = sum(r["verdict"] == "killed" and r.get("pass", 1) == 1 for r in rows)
    harness.write_json(args.out, {
        **harness.header("mutation_sample", argv), "seed": args.seed, "per_module": args.per_module,
        "modules": len(per), "mutants": len(rows), "killed": killed, "killed_first_pass": first,
        "equivalent": equivalent, "score": round(killed / max(len(rows), 1), 3),
        "score_without_equivalent": round(killed / max(len(rows) - equivalent, 1), 3),
        "per_module_verdicts": per, "results": rows,
        "note": "a mutant counts as killed when the tests that run its line fail, cannot be collected, or "
                "exceed --timeout; pass 2 = re-run after tests were added (--recheck)"},
        overwrite=True)
    print(f"{killed} of {len(rows)} mutants killed ({killed / max(len(rows), 1):.1%}) over {len(per)} modules; "
          f"{equivalent} equivalent: {killed / max(len(rows) - equivalent, 1):.1%} of the others")
    return 0


if __name__ == "__main__":
    sys.exit(main())
