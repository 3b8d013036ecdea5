"""Every point of a batch of uniform scenes equals its own ``epimech run`` (property-based).

A sweep of uniform scenes (``solver.kind = "uniform"``) is integrated as one vectorised batch
(:func:`epimech.run.uniform.memory.uniform_series`, the ``epimech sweep`` table); a single scene is run by
:func:`epimech.run.runner.run_loaded` into a directory (series.h5). The contract: each point of a
batch takes the steps its single run takes, whatever the other points of the batch do (their dt,
t_end, breakpoints, cut-backs, steady stops, failures), so its whole series equals the single run's
series.h5, every column, to 1e-10 of the column's scale. The reference is always the point's own
single run, never a batch.

Random batches (hypothesis), for each loading (stretch, contraction-elongation, shear) and scheme,
draw an energy per batch and per point the loading's values, dt, t_end, 0 to 3 breakpoints, a
steady-state tolerance, adaptive steps and forced cut-backs. A fixed-seed subset (5 batches per
loading and scheme) runs in ``make test``, also on 2 ranks (the single runs on the world
communicator); ``EPIMECH_HYPOTHESIS_EXAMPLES=100`` runs that many batches per loading and scheme from
random seeds, shrinking a failure to a small batch (serial only).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, currently_in_test_context, event, given, note, settings
from hypothesis import strategies as st
from runs import read_series

from epimech.errors import EpimechError
from epimech.run.runner import run_loaded
from epimech.run.stepping.control import run_breakpoints
from epimech.run.sweep.sweep import read_table, run_sweep
from epimech.run.sweep.work import SweepWork
from epimech.run.uniform.memory import uniform_series
from epimech.scene.loadings import make_loading
from epimech.scene.schema import Scene, load_scene
from epimech.scene.sweep_file import load_sweep

from mpi4py import MPI

SCENES = {
    "stretch": Path("demos/scenes/stretch_relaxation.toml").resolve(),
    "contraction_elongation": Path("demos/scenes/contraction_elongation.toml").resolve(),
    "shear": Path("demos/scenes/shear_flow.toml").resolve(),
}
SCHEMES = ("backward_euler", "bdf2", "midpoint")
#: Every scene here runs as a uniform field with the demo's steady-state test off (points set their own).
COMMON = ("solver.kind=uniform", "output.interval=0", "time.steady_tol=0.0")
#: Agreement required, relative to a column's scale (the Newton tolerance is 1e-12).
RTOL = 1e-10
#: The least scale of a column: the scenes' units (tau_r = eta1 = 1, cell area 1, Gamma(0) = 0.5) make
#: the unknowns O(1), and the Newton tolerance is relative to the largest of them, so a column that is
#: zero in exact arithmetic (a traction-free stress) carries round-off of that size, not of its own.
SCALE_FLOOR = 1.0
#: Columns a series must have for the comparison to mean anything.
ESSENTIAL = ("t", "dt", "t_eval", "c", "M", "grad_v", "sigma", "Dr", "newton_iterations", "cutbacks")

DEEP_EXAMPLES = int(os.environ.get("EPIMECH_HYPOTHESIS_EXAMPLES", "0"))
comm = MPI.COMM_WORLD


# --- points and batches ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Point:
    """One uniform scene: a demo scene with overrides. ``forced_cutbacks``: its first dt is chosen
    so large that its single run must cut the step back (checked against that run)."""

    loading: str
    overrides: tuple[str, ...]
    forced_cutbacks: bool = False

    def scene(self) -> Scene:
        return load_scene(SCENES[self.loading], [*COMMON, *self.overrides])

    def label(self, i: int) -> str:
        return f"point {i} ({self.loading}: {', '.join(self.overrides)})"


def setting(key: str, value: Any) -> str:
    """An override ``key=value`` with the value in TOML (floats by repr: exact)."""
    if isinstance(value, bool):
        return f"{key}={'true' if value else 'false'}"
    if isinstance(value, list):
        return f"{key}=[{', '.join(repr(float(v)) for v in value)}]"
    return f"{key}={value!r}" if not isinstance(value, str) else f"{key}={value}"


def rounded(x: float, digits: int = 4) -> float:
    """x to ``digits`` significant digits (readable overrides, exact in TOML)."""
    return float(f"{x:.{digits - 1}e}")


def log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: rounded(10.0**e))


def signed(lo: float, hi: float) -> st.SearchStrategy[float]:
    """A nonzero value with lo <= |x| <= hi (zero would drop an active coefficient: another structure)."""
    return st.tuples(st.sampled_from((-1.0, 1.0)), log_uniform(lo, hi)).map(lambda sx: sx[0] * sx[1])


@st.composite
def loading_values(draw: st.DrawFn, loading: str, forced: bool) -> tuple[dict[str, Any], float, float]:
    """The loading's (and active model's) values, dt and t_end of one point: tens of steps. A forced
    point takes a first dt far beyond what the loading allows for a Newton solve from M_n (measured:
    every such draw cuts back at least once on every scheme)."""
    values: dict[str, Any]
    if loading == "stretch":
        if forced:
            values = {"loading.rate": draw(log_uniform(5.0, 10.0)), "loading.ratio": draw(log_uniform(50.0, 200.0))}
            dt, t_end = draw(log_uniform(0.5, 0.8)), draw(log_uniform(1.5, 2.5))
        else:
            values = {"loading.rate": draw(log_uniform(0.5, 8.0)), "loading.ratio": draw(log_uniform(1.5, 6.0))}
            dt, t_end = draw(log_uniform(0.02, 0.1)), draw(log_uniform(0.5, 2.0))
    elif loading == "contraction_elongation":
        values = {
            "model.zetaQ": draw(signed(4.0, 8.0) if forced else signed(0.1, 1.5)),
            "model.betaQ": draw(signed(2.5, 4.0) if forced else signed(0.02, 0.5)),
            "signal.phi": rounded(draw(st.floats(0.0, math.pi))),
        }
        dt, t_end = (draw(log_uniform(5.0, 8.0)), 10.0) if forced else (draw(log_uniform(0.1, 0.5)), 4.0)
    else:
        values = {"loading.sigma_b": draw(log_uniform(20.0, 50.0) if forced else log_uniform(0.1, 5.0))}
        dt, t_end = (draw(log_uniform(2.0, 5.0)), 10.0) if forced else (draw(log_uniform(0.1, 0.5)), 4.0)
    if not forced:
        t_end = draw(st.sampled_from((t_end, rounded(t_end / 2))))
    return values, dt, t_end


@st.composite
def points(draw: st.DrawFn, loading: str, scheme: str, energy: str, adaptive: bool) -> Point:
    """One point of a batch: its loading, steps, 0-3 breakpoints, steady test, adaptivity, cut-backs."""
    forced = draw(st.sampled_from((False, False, True)))
    values, dt, t_end = draw(loading_values(loading, forced))
    # 0-3 breakpoints on a 1e-3 grid of (0, t_end): often on a step's end, sometimes just off it; a
    # forced point's come after its first dt (one before it would shorten the step that must fail)
    first = math.ceil(1000 * dt / t_end) + 1 if forced else 1
    fractions = draw(st.lists(st.integers(first, 999), max_size=3, unique=True))
    bps = sorted(rounded(t_end * f / 1000.0, 6) for f in fractions)
    ov = {**values, "model.energy": energy, "time.scheme": scheme, "time.dt": dt, "time.t_end": t_end}
    ov["time.breakpoints"] = bps
    if draw(st.booleans()):
        ov["time.steady_tol"] = draw(log_uniform(1e-4, 3e-2))
    if forced:
        ov["time.max_cutbacks"] = draw(st.sampled_from((0, 1, 6, 6)))  # 0, 1: the point may fail
    if adaptive:
        ov["time.adaptive"] = True
        ov["time.tolerance"] = draw(log_uniform(1e-4, 1e-2))
    return Point(loading, tuple(setting(k, v) for k, v in ov.items()), forced)


@st.composite
def batches(draw: st.DrawFn, loading: str, scheme: str, adaptive: bool = False) -> list[Point]:
    """2-4 points of one batch structure: loading type, energy, active coefficients, scheme (the
    Newton tolerance is the default). ``adaptive``: the first point adapts its steps, the others
    may; else none does."""
    energy = draw(st.sampled_from(("isotropic", "euler2")))
    n = draw(st.integers(2, 4))
    flags = [adaptive] + [adaptive and draw(st.booleans()) for _ in range(n - 1)]
    pts = [draw(points(loading, scheme, energy, a)) for a in flags]
    event(f"{scheme}, breakpoint counts {sorted({breakpoint_count(p.scene()) for p in pts})}")
    return pts


def breakpoint_count(scene: Scene) -> int:
    """How many breakpoints the point's step control hits (the loading's and time.breakpoints)."""
    bps = set(run_breakpoints(make_loading(loading=scene.loading).breakpoints, scene.time))
    return sum(0.0 < b < scene.time.t_end for b in bps)


# --- single runs and the comparison ---------------------------------------------------------------
@dataclass
class Run:
    """A run's series (columns over its rows), status, error and counts."""

    series: dict[str, np.ndarray]
    status: str
    error: str | None
    cutbacks: int
    steady: bool


def single_run(scene: Scene, out: Path) -> Run:
    """The point's own ``epimech run`` (run_loaded on the world communicator): series.h5 and run.json."""
    # a failed run's status and error are in run.json, its series up to the failure in series.h5
    with contextlib.suppress(EpimechError):
        run_loaded(scene, out, progress=False, quiet=True, comm=comm)
    info = comm.bcast(json.loads((out / "run.json").read_text()) if comm.rank == 0 else None, root=0)
    series = read_series(out, comm)
    return Run(series, info["status"], info["error"], int(info["cutbacks"]), bool(info["steady"]))


def batch_runs(scenes: Sequence[Scene]) -> list[Run]:
    """The scenes as one call of uniform_series (every point of one structure in one batch)."""
    runs = []
    for r in uniform_series(scenes):
        s = r["series"]
        runs.append(Run(s, r["status"], r["error"], int(np.sum(s["cutbacks"])) if s else 0, False))
    return runs


def scale(col: np.ndarray) -> float:
    finite = np.abs(col[np.isfinite(col)])
    return max(SCALE_FLOOR, float(finite.max()) if finite.size else 0.0)


def values(row: np.ndarray) -> str:
    return ", ".join(f"{v:.10g}" for v in row) if row.size > 1 else f"{row[0]:.10g}"


def column_difference(key: str, got: np.ndarray, ref: np.ndarray, t: np.ndarray) -> str | None:
    """Where column ``key`` of a batch point (got) leaves its single run's (ref): the first differing
    row, both values, the difference and how many rows differ; None where they agree (NaN = NaN)."""
    n = min(len(got), len(ref))
    g = np.asarray(got[:n], dtype=float).reshape(n, -1)
    r = np.asarray(ref[:n], dtype=float).reshape(n, -1)
    tol = RTOL * scale(r)
    diff = np.abs(g - r)
    bad = ~((diff <= tol) | (np.isnan(g) & np.isnan(r)))
    rows = np.flatnonzero(bad.any(axis=1))
    if not rows.size:
        return None
    j = int(rows[0])
    finite = diff[bad & np.isfinite(diff)]
    return (
        f"column {key!r} differs first at row {j} (t = {t[j]:.6g}): batch [{values(g[j])}] against single "
        f"run [{values(r[j])}], difference {float(np.nanmax(diff[j])):.3g} > {tol:.3g}; {rows.size} of {n} "
        f"rows differ, the largest by {float(finite.max()) if finite.size else math.nan:.3g}"
    )


def run_differences(got: Run, ref: Run) -> list[str]:
    """Every way a batch point's run differs from its single run (empty: the same run)."""
    out = []
    if (got.status, got.error) != (ref.status, ref.error):
        out.append(f"batch {got.status} ({got.error}) against single run {ref.status} ({ref.error})")
    shared = sorted(set(got.series) & set(ref.series))
    missing = [k for k in ESSENTIAL if k not in shared]
    if missing:
        out.append(f"columns {missing} missing (batch has {sorted(got.series)}, single {sorted(ref.series)})")
        return out
    t = ref.series["t"]
    out += [d for k in shared if (d := column_difference(k, got.series[k], ref.series[k], t))]
    ng, nr = len(got.series["t"]), len(t)
    if ng != nr:
        out.append(
            f"{ng} rows in the batch against {nr} in the single run (t_final {got.series['t'][-1]:.6g} "
            f"against {t[-1]:.6g})"
        )
    return out


def check_batch(pts: Sequence[Point], work: Path, exercised: Callable[[Sequence[Run]], None] | None = None) -> None:
    """Run ``pts`` as one batch and each alone; assert every point equals its single run.
    ``exercised(single runs)`` asserts first what the single runs went through (the property is then
    not vacuous whatever the batch does)."""
    scenes = [p.scene() for p in pts]
    got = batch_runs(scenes)
    problems, refs = [], []
    for i, (p, scene, g) in enumerate(zip(pts, scenes, got, strict=True)):
        ref = single_run(scene, work / f"p{i}")
        refs.append(ref)
        label = p.label(i)
        if currently_in_test_context():  # hypothesis reports these with a failing example
            note(f"{label}: single run {ref.status}, {len(ref.series['t']) - 1} steps, {ref.cutbacks} cut-backs")
        if diffs := run_differences(g, ref):
            problems.append("\n  ".join([f"{label}:", *diffs]))
        if p.forced_cutbacks:  # its first step failed: cut back, or with max_cutbacks = 0 the run failed
            no_retry = scene.time.max_cutbacks == 0 and ref.status == "failed"
            assert ref.cutbacks > 0 or no_retry, f"{label}: its single run took no cut-back (not a forced one)"
        if currently_in_test_context():  # statistics of what the examples exercised (--hypothesis-show-statistics)
            for what, happened in (("cut-backs", ref.cutbacks > 0), ("a steady stop", ref.steady)):
                if happened:
                    event(f"a point with {what}")
            if ref.status == "failed":
                event("a failed point")
    if exercised is not None:
        exercised(refs)
    if problems:  # raised as it is: the message is the report (pytest would repeat the list)
        raise AssertionError(
            f"{len(problems)} of {len(pts)} batch points differ from their single runs:\n" + "\n".join(problems)
        )


# --- work directories shared by the ranks ---------------------------------------------------------
_examples = itertools.count()


def example_dir(root: Path) -> Path:
    """A fresh directory of one example (the same name on every rank: examples run in step)."""
    return root / f"example{next(_examples):05d}"


def cleanup(path: Path) -> None:
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)
    comm.barrier()


# --- the properties ------------------------------------------------------------------------------
def property_settings(examples: int) -> settings:
    """The fixed-seed subset (``examples``, no shrinking: the failure message names point, column and
    row), or with EPIMECH_HYPOTHESIS_EXAMPLES more examples from random seeds, shrunk (serial runs
    only: on several ranks every rank must draw the same examples)."""
    deep = DEEP_EXAMPLES > 0 and comm.size == 1
    return settings(
        max_examples=DEEP_EXAMPLES if deep else examples,
        deadline=None,
        derandomize=not deep,
        database=None,
        phases=(Phase.explicit, Phase.generate, Phase.target, Phase.shrink)
        if deep
        else (Phase.explicit, Phase.generate),
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
        print_blob=deep,
    )


@pytest.mark.mpi
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("loading", list(SCENES))
@property_settings(examples=5)
@given(data=st.data())
def test_batch_points_equal_their_single_runs(shared_tmp: Path, loading: str, scheme: str, data: st.DataObject) -> None:
    """Fixed steps: mixed breakpoint counts, cut-backs, failures and steady stops in one batch."""
    pts = data.draw(batches(loading, scheme), label="batch")
    d = example_dir(shared_tmp)
    try:
        check_batch(pts, d)
    finally:
        cleanup(d)


@pytest.mark.mpi
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("loading", list(SCENES))
@property_settings(examples=2)
@given(data=st.data())
def test_adaptive_batch_points_equal_their_single_runs(
    shared_tmp: Path, loading: str, scheme: str, data: st.DataObject
) -> None:
    """Adaptive steps (time.adaptive) in some or all points of a batch."""
    pts = data.draw(batches(loading, scheme, adaptive=True), label="batch")
    d = example_dir(shared_tmp)
    try:
        check_batch(pts, d)
    finally:
        cleanup(d)


# --- the reported cases and what the property exercises -----------------------------------------
def stretch_rates(scheme: str) -> list[Point]:
    """The reported sweep: four stretch rates, t_end = 1, dt = 0.05, two of them with a breakpoint
    of their own (the loading's end of stretch is a breakpoint for rates above ln 5 = 1.61)."""
    base = (f"time.scheme={scheme}", "time.t_end=1.0", "time.dt=0.05")
    bps = ([], [0.5], [], [0.25, 0.75])
    return [
        Point("stretch", (*base, f"loading.rate={r}", setting("time.breakpoints", b)))
        for r, b in zip((1.0, 2.0, 4.0, 8.0), bps, strict=True)
    ]


def shear_stresses(scheme: str) -> list[Point]:
    """Shear at sigma_b = 0.5, 5 and 20 (the issue's largest difference was at 20), one with two
    breakpoints and two without."""
    base = (f"time.scheme={scheme}", "time.t_end=4.0", "time.dt=0.25")
    bps = ([], [1.0, 2.5], [])
    return [
        Point("shear", (*base, f"loading.sigma_b={s}", setting("time.breakpoints", b)))
        for s, b in zip((0.5, 5.0, 20.0), bps, strict=True)
    ]


def steady_stops(scheme: str) -> list[Point]:
    """Contraction-elongation to a steady state in two points (one after a breakpoint), not the third."""
    base = (f"time.scheme={scheme}", "time.dt=0.5")
    return [
        Point("contraction_elongation", (*base, "time.t_end=30.0", "time.steady_tol=1e-4", "model.zetaQ=-0.5")),
        Point(
            "contraction_elongation",
            (*base, "time.t_end=30.0", "time.steady_tol=1e-3", "model.zetaQ=0.8", "time.breakpoints=[7.3]"),
        ),
        Point("contraction_elongation", (*base, "time.t_end=6.0", "model.zetaQ=-1.0", "model.betaQ=0.2")),
    ]


def forced_cutbacks(scheme: str) -> list[Point]:
    """Stretch at rate 1 (dt = 0.05: no cut-back), at rate 8 to a = 100 with dt = 0.6 (cut back: the
    step from M0 I does not converge), and that with max_cutbacks = 0 (fails at its first step)."""
    base = (f"time.scheme={scheme}", "time.t_end=2.0")
    fast = ("loading.rate=8.0", "loading.ratio=100.0", "time.dt=0.6")
    return [
        Point("stretch", (*base, "loading.rate=1.0", "time.dt=0.05", "time.breakpoints=[0.4]")),
        Point("stretch", (*base, *fast), forced_cutbacks=True),
        Point("stretch", (*base, *fast, "time.max_cutbacks=0", "time.breakpoints=[1.3]")),
    ]


def exercised_steady(refs: Sequence[Run]) -> None:
    assert [r.steady for r in refs] == [True, True, False]
    assert all(r.series["t"][-1] < 30.0 for r in refs[:2])


def exercised_cutbacks(refs: Sequence[Run]) -> None:
    assert refs[0].cutbacks == 0 and refs[1].cutbacks > 0
    assert [r.status for r in refs] == ["completed", "completed", "failed"]


CASES = {
    "stretch rates": (stretch_rates, None),
    "shear stresses": (shear_stresses, None),
    "steady stops": (steady_stops, exercised_steady),
    "forced cut-backs": (forced_cutbacks, exercised_cutbacks),
}


@pytest.mark.mpi
@pytest.mark.parametrize("scheme", SCHEMES)
@pytest.mark.parametrize("case", list(CASES))
def test_reported_batches_equal_their_single_runs(shared_tmp: Path, case: str, scheme: str) -> None:
    """The issue's batches, one call of uniform_series each, against each point's own run."""
    make, exercised = CASES[case]
    pts = make(scheme)
    counts = [breakpoint_count(p.scene()) for p in pts]
    if case in ("stretch rates", "shear stresses"):
        assert len(set(counts)) > 1  # mixed breakpoint counts in one batch: what the bug needs
    check_batch(pts, shared_tmp / "runs", exercised)


# --- the sweep over the world communicator --------------------------------------------------------
SWEEP = """[sweep]
scene = "{scene}"
set = {overrides}
[grid]
"loading.rate" = [1.0, 2.0, 4.0, 8.0]
"time.breakpoints" = [[], [0.5], [0.2, 0.45, 0.8]]
"""
#: The table's columns that come from the point's last series row, and the series column they are.
FINAL = {"t_final": "t", "c": "c", "theta": "theta"}


def final_row(run: Run) -> dict[str, float]:
    """What a sweep's table holds of a run: its last series row, steps and Newton iterations."""
    s = run.series
    row = {k: float(s[col][-1]) for k, col in FINAL.items()}
    row["steps"] = len(s["t"]) - 1
    row["newton_iterations"] = int(np.sum(s["newton_iterations"]))
    for name in ("M", "grad_v", "sigma"):
        for (a, b), v in zip(("xx", "xy", "yx", "yy"), np.ravel(s[name][-1]), strict=True):
            row[f"{name}_{a}{b}"] = float(v)
    return row


def table_differences(label: str, table: Mapping[str, np.ndarray], i: int, ref: Run) -> list[str]:
    out = []
    if (str(table["status"][i]), str(table["error"][i]) or None) != (ref.status, ref.error):
        out.append(f"{label}: table {table['status'][i]} ({table['error'][i]}) against {ref.status} ({ref.error})")
    for k, want in final_row(ref).items():
        got = float(table[k][i])
        tol = RTOL * max(SCALE_FLOOR, abs(want) if math.isfinite(want) else 0.0)
        if not (abs(got - want) <= tol or (math.isnan(got) and math.isnan(want))):
            out.append(f"{label}: table column {k!r}: {got!r} against the single run's {want!r} ({got - want:.3g})")
    return out


@pytest.mark.mpi
@pytest.mark.parametrize("scheme", SCHEMES)
def test_sweep_points_over_the_ranks_equal_their_single_runs(shared_tmp: Path, scheme: str) -> None:
    """``epimech sweep`` on the world communicator (its batches over the ranks, each batch mixing
    breakpoint counts): every table row is its point's single run, also run on the world
    communicator (its last row, step count and Newton iterations)."""
    d = shared_tmp
    overrides = json.dumps([*COMMON, f"time.scheme={scheme}", "time.t_end=1.0", "time.dt=0.05"])
    if comm.rank == 0:
        (d / "s.toml").write_text(SWEEP.format(scene=SCENES["stretch"], overrides=overrides))
    comm.barrier()
    sweep = load_sweep(d / "s.toml")
    tasks = SweepWork(sweep, d / "unused", comm, False).tasks(list(range(len(sweep.points))))
    counts = [{breakpoint_count(sweep.scenes[i]) for i in t.points} for t in tasks]
    assert all(t.batched for t in tasks) and any(len(c) > 1 for c in counts)  # batches mix the counts
    run_sweep(sweep, d / "out", comm, progress=False)
    table = comm.bcast(read_table(d / "out" / "sweep.h5") if comm.rank == 0 else None, root=0)
    assert list(table["point"]) == list(range(len(sweep.points)))
    problems = []
    for i, scene in enumerate(sweep.scenes):
        ref = single_run(scene, d / f"single{i}")
        problems += table_differences(f"point {i} ({sweep.points[i]})", table, i, ref)
    if problems:
        raise AssertionError(f"{len(problems)} table values differ from the single runs:\n" + "\n".join(problems))
