"""Property-based fuzzer of the scene schema (hypothesis): bad input never gets through unnamed.

    .venv/bin/python benchmarks/fuzz_scene.py [--examples N] [--seed S] [--timeout 30]

A case is a demo scene (contraction-elongation, stretch or shear) with 1-4 keys set to random values:
for every key of every section (and [[boundary]] entries), well-typed values (the key's choices, numbers
near its default, expressions of x, y, X, Y, t for a field), ill-typed ones (a string for a number, a list
for a string, ...), extremes (0, -0, negative, 5e-324, 1e-300, 1e300, the largest float, inf, -inf, NaN,
huge integers, long strings, deeply nested expressions). Each case is loaded (``load_scene``) and, if it
loads, run on the uniform path (``solver.kind = "uniform"``: milliseconds per step) with a wall-clock
limit. The property: every case

- is refused at load time with an :class:`~epimech.errors.EpimechError` whose message names one of the
  keys it sets (``section.key`` or the bare key) or the failure, or
- runs and either completes with a finite, SPD M in every row of series.h5, or stops with an
  ``EpimechError`` (a named failure) leaving a readable series.h5 and run.json behind;

and never raises anything else (a traceback), never exceeds the time limit (a hang), never completes
with NaN/Inf, and never touches another run's output (a sibling run directory made first is compared
byte for byte). Form compilation is not timed (a first FFCx compile on a loaded machine can take
longer than the limit). A scene with more than MAX_STEPS fixed steps, or one that asks for the 2D
solver, is only loaded (reported as "not run"); output.series is always on (the property is read
from it). The JSON table (cases tried, outcomes by class, violations with their cases) goes to
benchmarks/results/fuzz_scene.json, the plot next to it; the fast seeded subset is
tests/test_scene_fuzz.py. Exit status 1 if there is a violation.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import signal
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SCENES = ("contraction_elongation", "stretch_relaxation", "shear_flow")
#: Fixed-step runs longer than this are only loaded (a legitimate long run is not a hang).
MAX_STEPS = 2000

FLOAT_EXTREMES = (0.0, -0.0, -1.0, 5e-324, 1e-300, 1e-12, 1e300, sys.float_info.max, math.inf, -math.inf, math.nan)
INT_EXTREMES = (0, -1, 1, 2**31, 2**63 - 1, 10**30)
NAMES = ("x", "y", "X", "Y", "t")
FUNCTIONS = ("sin", "cos", "exp", "ln", "sqrt", "abs", "tanh", "atan", "cosh")


@dataclass
class Result:
    """One case: what it set, its outcome class and message, and a violation (empty if none)."""

    scene: str
    settings: dict[str, Any]
    outcome: str  # refused | completed | stopped | not run | violation classes
    message: str
    seconds: float
    violation: str = ""


# ---- value strategies ---------------------------------------------------------------------------
def numbers() -> st.SearchStrategy[float]:
    return st.one_of(
        st.sampled_from(FLOAT_EXTREMES),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(min_value=-10.0, max_value=10.0),
    )


def expressions(max_leaves: int = 12) -> st.SearchStrategy[str]:
    """Random expression strings: numbers (also huge or integer powers), names, operators, calls."""
    leaf = st.one_of(
        st.sampled_from(NAMES),
        st.sampled_from(("pi", "e", "0", "1", "9", "1e308", "1e-320", "2.5")),
        st.floats(allow_nan=False, allow_infinity=False).map(repr),
    )

    def extend(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        return st.one_of(
            st.tuples(inner, st.sampled_from(("+", "-", "*", "/", "**")), inner).map(
                lambda a: f"({a[0]} {a[1]} {a[2]})"
            ),
            st.tuples(st.sampled_from(FUNCTIONS), inner).map(lambda a: f"{a[0]}({a[1]})"),
            inner.map(lambda a: f"-{a}"),
            st.tuples(inner, inner).map(lambda a: f"conditional(lt({a[0]}, {a[1]}), {a[0]}, {a[1]})"),
        )

    plain = st.recursive(leaf, extend, max_leaves=max_leaves)
    nasty = st.sampled_from(
        (
            "9**9**9",
            "x * 9**9**9",
            "exp(exp(exp(10)))",
            "1/0",
            "(-8)**(1/3)",
            "sqrt(-1)",
            "ln(0)",
            "1" + "+1" * 3000,
            "sin(" * 80 + "x" + ")" * 80,
            "-" * 200 + "1",
            "(" * 300 + "1" + ")" * 300,
            "x" * 100_000,
            "__import__('os')",
            "x.real",
            "[1, 2]",
            "lambda: 1",
            "1 if x else 2",
            "sin",
            "lt(x, 1)",
            "\x00",
            "",
        )
    )
    return st.one_of(plain, nasty)


def strings() -> st.SearchStrategy[str]:
    return st.one_of(st.text(max_size=40), st.sampled_from(("", " ", "a" * 100_000, "é∂\u200b", "../../etc")))


def ill_typed() -> st.SearchStrategy[Any]:
    return st.one_of(
        st.booleans(),
        st.lists(st.integers(), max_size=3),
        st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
        strings(),
        numbers(),
        st.sampled_from(INT_EXTREMES),
    )


def plausible(spec: Any) -> st.SearchStrategy[Any]:
    """Well-typed values a user would write: a choice, the default scaled by 1/3..3 (or negated), a flag."""
    if spec.choices:
        return st.sampled_from(spec.choices)
    if bool in spec.types:
        return st.booleans()
    if isinstance(spec.default, (int, float)) and math.isfinite(spec.default):
        base = spec.default or 1.0
        scaled = st.floats(min_value=1 / 3, max_value=3.0).map(lambda f, b=base: b * f)
        if isinstance(spec.default, int):
            return st.integers(min_value=0, max_value=max(3, 3 * int(spec.default)))
        return st.one_of(scaled, scaled.map(lambda v: -v), st.just(0.0))
    return st.just(spec.default)


def value_for(spec: Any) -> st.SearchStrategy[Any]:
    """Plausible values (two draws in three), well-typed values of every kind (choices, numbers, expressions,
    tables, lists) and ill-typed ones."""
    return st.one_of(plausible(spec), plausible(spec), wild(spec))


def wild(spec: Any) -> st.SearchStrategy[Any]:
    options: list[st.SearchStrategy[Any]] = [ill_typed()]
    if spec.choices:
        options.append(st.sampled_from(spec.choices))
    types = spec.types
    if float in types:
        base = spec.default if isinstance(spec.default, float) and math.isfinite(spec.default) else 1.0
        options += [numbers(), st.floats(min_value=1e-3, max_value=1e3).map(lambda f, b=base: b * f)]
    if int in types and bool not in types:
        options += [st.sampled_from(INT_EXTREMES), st.integers(min_value=-5, max_value=200)]
    if str in types:
        options += [strings(), expressions()] if float in types else [strings()]
    if dict in types:
        options.append(st.dictionaries(st.sampled_from(("tissue", "hinge", "blade", "")), numbers(), max_size=3))
    if list in types:
        options.append(st.lists(st.one_of(numbers(), strings(), expressions()), max_size=4))
    if bool in types:
        options.append(st.booleans())
    return st.one_of(*options)


def boundary_entries() -> st.SearchStrategy[list[dict[str, Any]]]:
    entry = st.fixed_dictionaries(
        {"name": st.sampled_from(("left", "right", "top", "bottom", "nowhere"))},
        optional={
            "type": st.one_of(st.sampled_from(("velocity", "traction", "free", "anchored")), ill_typed()),
            "value": st.one_of(
                st.lists(st.one_of(numbers(), expressions(), st.just("free")), min_size=0, max_size=3), ill_typed()
            ),
        },
    )
    return st.lists(entry, min_size=1, max_size=2)


@st.composite
def cases(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    """(demo scene name, {section: {key: value}} or {"boundary": [...]}) with 1-4 keys set."""
    from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA

    keys = [(s, k) for s, ks in SCHEMA.items() if s not in ARRAY_SECTIONS for k in ks] + [("boundary", "")]
    chosen = draw(st.lists(st.sampled_from(keys), min_size=1, max_size=4, unique=True))
    table: dict[str, Any] = {}
    for section, name in chosen:
        if section == "boundary":
            table["boundary"] = draw(boundary_entries())
        else:
            table.setdefault(section, {})[name] = draw(value_for(SCHEMA[section][name]))
    return draw(st.sampled_from(SCENES)), table


# ---- one case -----------------------------------------------------------------------------------
class Hang(BaseException):
    """The wall-clock limit of a case (a BaseException: no ``except Exception`` in the code under test
    turns it into an outcome)."""


#: Code that compiles forms (FFCx, cffi, the C compiler's driver): a case is not timed while it runs,
#: since a first compile on a loaded machine can take longer than the limit, and interrupting it
#: would leave a half-written cache entry.
_COMPILERS = ("/ffcx/", "/cffi/", "dolfinx/jit.py", "/setuptools/", "/distutils/")


def _compiling(frame: Any) -> bool:
    while frame is not None:
        if any(p in frame.f_code.co_filename for p in _COMPILERS):
            return True
        frame = frame.f_back
    return False


@contextmanager
def time_limit(seconds: float, hard: float = 600.0, tick: float = 0.5) -> Iterator[None]:
    """Raise :class:`Hang` after ``seconds`` of wall time outside form compilation (``hard``: in all),
    looking every ``tick`` seconds."""
    t0 = time.perf_counter()
    left = [seconds]

    def alarm(signum: int, frame: Any) -> None:
        if not _compiling(frame):
            left[0] -= tick
        if left[0] <= 0 or time.perf_counter() - t0 > hard:
            signal.setitimer(signal.ITIMER_REAL, 0)
            raise Hang(f"no result after {time.perf_counter() - t0:.0f} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, tick, tick)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _names_a_key(message: str, table: dict[str, Any]) -> bool:
    """Whether an error message names one of the keys the case sets (or its [[boundary]] entry)."""
    words = ["boundary", "[boundary]"]
    for section, keys in table.items():
        if isinstance(keys, dict):
            words += [f"{section}.{k}" for k in keys] + [str(k) for k in keys if str(k)]
            words.append(f"[{section}]")
    return any(re.search(rf"(?<![A-Za-z0-9_]){re.escape(w)}(?![A-Za-z0-9_])", message) for w in words if w)


def merged(scene: str, table: dict[str, Any]) -> dict[str, Any]:
    """The demo scene's table with the case's values set."""
    import tomllib

    raw = tomllib.loads((ROOT / "demos" / "scenes" / f"{scene}.toml").read_text())
    for section, value in table.items():
        if isinstance(value, dict) and isinstance(raw.get(section), dict):
            raw[section] = {**raw[section], **value}
        else:
            raw[section] = value
    return raw


def _check_run(out: Path) -> str:
    """A violation of a completed run's series (NaN/Inf, an indefinite M), or ''."""
    import h5py
    import numpy as np

    with h5py.File(out / "series.h5", "r") as f:
        M, lam = f["M"][...], f["min_eig_M"][...]
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(lam))):
        return "completed with NaN/Inf in series.h5"
    if not np.all(lam > 0):
        return "completed with an indefinite M"
    return ""


def _readable(out: Path) -> bool:
    """Whether a stopped run's run.json and series.h5 (if written) can be read back."""
    import h5py

    try:
        if (out / "run.json").is_file():
            json.loads((out / "run.json").read_text())
        if (out / "series.h5").is_file():
            with h5py.File(out / "series.h5", "r") as f:
                _ = [f[k][...] for k in f if hasattr(f[k], "shape")]
    except Exception:  # noqa: BLE001 - an unreadable output is the violation reported
        return False
    return True


def run_case(scene: str, table: dict[str, Any], work: Path, timeout: float = 30.0) -> Result:
    """Load and (if it loads, on the uniform path) run one case; classify its outcome."""
    from epimech.errors import EpimechError
    from epimech.run.runner import run_loaded
    from epimech.scene.schema import load_scene

    from mpi4py import MPI

    raw = merged(scene, table)
    raw.setdefault("solver", {}).setdefault("kind", "uniform")
    if isinstance(raw.get("output"), dict) and isinstance(raw["output"].get("series", True), bool):
        raw["output"]["series"] = True  # the property is checked on series.h5 (an ill-typed value stays)
    out = work / "run"
    t0 = time.perf_counter()
    stage = "load"
    try:
        with time_limit(timeout):
            s = load_scene(raw=raw)
            steps = s.time.t_end / s.time.dt
            if s.solver.kind != "uniform" or (not s.time.adaptive and steps > MAX_STEPS):
                why = "2D solver" if s.solver.kind != "uniform" else f"{steps:.3g} steps"
                return Result(scene, table, "not run", why, time.perf_counter() - t0)
            stage = "run"
            run_loaded(s, out, progress=False, comm=MPI.COMM_SELF, quiet=True)
    except Hang as e:
        return Result(scene, table, "hang", f"{stage}: {e}", time.perf_counter() - t0, f"hang at {stage}")
    except EpimechError as e:
        message = f"{type(e).__name__}: {e}"
        wall = time.perf_counter() - t0
        if stage == "load":
            bad = "" if _names_a_key(str(e), table) else "refusal names none of the keys set"
            return Result(scene, table, "refused", message, wall, bad)
        return Result(scene, table, "stopped", message, wall, "" if _readable(out) else "output not readable")
    except Exception as e:  # noqa: BLE001 - what the fuzzer looks for
        message = f"{type(e).__name__}: {e}"
        return Result(scene, table, "traceback", message, time.perf_counter() - t0, f"{stage}: {message}")
    try:
        violation = _check_run(out)
    except Exception as e:  # noqa: BLE001 - a completed run whose series cannot be read
        violation = f"completed, but series.h5 cannot be read ({type(e).__name__}: {e})"
    return Result(scene, table, "completed", "", time.perf_counter() - t0, violation)


class Fuzzer:
    """Runs cases in a scratch directory next to an earlier run that no case may touch."""

    def __init__(self, work: Path, timeout: float = 30.0) -> None:
        self.work, self.timeout = work, timeout
        self.results: list[Result] = []
        self.earlier = work / "earlier"
        self.earlier.mkdir(parents=True, exist_ok=True)
        (self.earlier / "run.json").write_text('{"earlier": true}\n')
        self.before = (self.earlier / "run.json").read_bytes()

    def __call__(self, case: tuple[str, dict[str, Any]]) -> Result:
        scratch = Path(tempfile.mkdtemp(dir=self.work))
        try:
            r = run_case(*case, scratch, self.timeout)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        if (self.earlier / "run.json").read_bytes() != self.before:
            r.violation = r.violation or "an earlier run's output changed"
        self.results.append(r)
        return r


def fuzz(examples: int, seed: int, work: Path, timeout: float = 30.0, progress: bool = False) -> list[Result]:
    """``examples`` cases drawn with a fixed seed (the same cases for the same seed)."""
    fuzzer = Fuzzer(work, timeout)
    t0 = time.perf_counter()

    @settings(
        max_examples=examples,
        derandomize=False,
        database=None,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        phases=("generate",),
    )
    @given(cases())
    def one(case: tuple[str, dict[str, Any]]) -> None:
        r = fuzzer(case)
        if progress and len(fuzzer.results) % 25 == 0:
            n = len(fuzzer.results)
            print(f"[{n}/{examples} {time.perf_counter() - t0:5.0f} s] last: {r.outcome}", file=sys.stderr, flush=True)

    hypothesis_seed(seed)(one)()
    return fuzzer.results


def summary(results: list[Result]) -> dict[str, Any]:
    by_class = Counter(r.outcome for r in results)
    violations = [asdict(r) for r in results if r.violation]
    keys = Counter(
        f"{s}.{k}" if k else s
        for r in results
        for s, v in r.settings.items()
        for k in (v if isinstance(v, dict) else [""])
    )
    return {
        "cases": len(results),
        "outcomes": dict(by_class.most_common()),
        "violations": len(violations),
        "violating_cases": [{**v, "settings": repr(v["settings"])[:500]} for v in violations[:50]],
        "keys_covered": len(keys),
        "slowest_seconds": max((r.seconds for r in results), default=0.0),
        "median_seconds": sorted(r.seconds for r in results)[len(results) // 2] if results else 0.0,
        "examples_by_class": {k: next(r.message[:300] for r in results if r.outcome == k) for k in by_class},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds a case may take before it is a hang")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "fuzz_scene")
    args = ap.parse_args(argv)
    import logging

    from common import machine, pyplot, save_figure, write_result

    logging.getLogger("epimech").setLevel(logging.CRITICAL)
    started = machine()
    shutil.rmtree(args.work, ignore_errors=True)
    t0 = time.perf_counter()
    results = fuzz(args.examples, args.seed, args.work, args.timeout, progress=True)
    wall = time.perf_counter() - t0
    table = {"seed": args.seed, "timeout_s": args.timeout, "max_steps": MAX_STEPS, "wall_s": wall, **summary(results)}
    write_result("fuzz_scene", table, started)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3))
    names = list(table["outcomes"])
    ax.barh(names, [table["outcomes"][n] for n in names])
    ax.set_xlabel("cases")
    ax.set_title(f"scene fuzzer: {len(results)} cases, {table['violations']} violations")
    save_figure(fig, "fuzz_scene")
    print(json.dumps({k: table[k] for k in ("cases", "outcomes", "violations")}), file=sys.stderr)
    return 1 if table["violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
