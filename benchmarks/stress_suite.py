"""Stress-test suite: large deformations, fast loading, large steps, instability thresholds, activity.

    .venv/bin/python benchmarks/stress_suite.py [--fast] [--out DIR] [--only SUBSTRING]

Every case is a small scene run in this process for both shape formulations (``direct``, ``log``).
The table (CSV + JSON + markdown) lists per run: the outcome (completed, or the named failure), whether
M stayed SPD, its smallest eigenvalue, Newton iterations, dt cut-backs, and the error against the
reduced stretch equation (:func:`epimech.analysis.closed_forms.stretch_c`) where it applies. The suite's own
check: every run either completes with a finite, SPD M or stops with a named failure
(:class:`epimech.errors.EpimechError`); anything else (a silent NaN, an indefinite M in a completed
run, an unnamed exception) is a violation and the script exits with status 1.

Groups (tau_r = eta1 / (2 Gamma(0)) = 1 with the default parameters):

- ``stretch``: uniform stretch to a in {5, 10, 20} at lambda tau_r in {1, 10, 50}, then relaxation
  over 2 tau_r, with dt / tau_r in {0.01, 0.1, 1} and the midpoint rule (``--schemes`` adds others);
- ``shape``: gamma0 = 0.9 and 1.1 times the shape-instability threshold -4 pi kappa0 sqrt(M0)
  (stable/unstable c = 0; the reduced equation still applies: c relaxes to c* > 0 below it);
- ``area``: compressible, gamma0 = 0.9 and 1.1 times the area-instability threshold
  gamma0 = 4 K A^(3/2) / (pi^(1/2) (cosh c)^(1/2)) at c = 0, A = 1 (A0 chosen so that A = 1 is at
  rest), after a small stretch (a = 1.2) that perturbs the area;
- ``input``: bad inputs, each refused by name before any step (an integer power
  9**9**9, loading.rate = inf, time.t_end = inf, a user energy os:system, mu' != mu'', an overflowing
  boundary expression), and contraction-elongation on a 2 x 1 box at an oblique signal, whose 2D run
  must equal the uniform run (no rigid rotation from the rotation tie);
- ``active``: a tissue held on its left side only, driven by a signal-oriented active stress
  zetaQ = +-0.5 along y (phi = pi/2; active contraction-elongation) with shape-aligned feedback
  zeta2 = +-1 (extensile > 0, contractile < 0), dmu = 1.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import re
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

M0 = 1.0 / math.pi
KAPPA0 = 0.4 / (2.0 * math.pi)
K_AREA = 10.0


@dataclass
class Case:
    group: str
    name: str
    raw: dict[str, Any]
    reference: dict[str, float] | None = None  # stretch_c parameters (rate, ratio, model values)
    refusal: str = ""  # bad input: a regex that the named error, raised before any step, must match
    uniform: bool = False  # compare the 2D run with the uniform run of the same scene


@dataclass
class Outcome:
    group: str
    case: str
    formulation: str
    scheme: str
    dt: float
    outcome: str  # "completed" or the failure's name
    message: str
    spd: bool
    min_eig_M: float
    c_max: float
    area_change: float  # A(t_reached) / A(0) - 1 (tissue area; 0 in the incompressible model)
    t_reached: float
    steps: int
    newton_iterations: int
    max_newton_per_step: int
    cutbacks: int
    error_c: float | None
    wall_time: float
    violation: str = ""
    diff_uniform: float | None = None  # max |2D - uniform| over theta and L_xy - L_yx (``Case.uniform``)


def shape_threshold(kappa0: float = KAPPA0, m0: float = M0) -> float:
    """gamma0 below which c = 0 is unstable: f''(0) = pi gamma0 sqrt(M0)/2 + 2 pi^2 kappa0 M0 = 0 (Eqs. A12-A13)."""
    return -4.0 * math.pi * kappa0 * math.sqrt(m0)


def area_threshold(K: float = K_AREA, A: float = 1.0, c: float = 0.0) -> float:
    """gamma0 above which dP/dA > 0 (area instability): gamma0 = 4 K A^(3/2) / sqrt(pi cosh c).

    From f(A) = K/2 (A - A0)^2 + gamma0 sqrt(pi A cosh c) + 2 pi kappa0 A cosh c (Eq. A9),
    P = -df/dA and dP/dA = -K + gamma0 sqrt(pi cosh c) / (4 A^(3/2)). The paper prints cosh c
    without the square root.
    """
    return 4.0 * K * A**1.5 / math.sqrt(math.pi * math.cosh(c))


def rest_area_A0(gamma0: float, K: float = K_AREA, kappa0: float = KAPPA0) -> float:
    """A0 for which A = 1 (M0 = 1/pi) has P = 0 at c = 0: A0 = 1 + (gamma0 sqrt(pi)/2 + 2 pi kappa0) / K."""
    return 1.0 + (gamma0 * math.sqrt(math.pi) / 2.0 + 2.0 * math.pi * kappa0) / K


def _stretch_raw(rate: float, ratio: float, dt: float, t_relax: float, **model: Any) -> dict[str, Any]:
    t_stop = math.log(ratio) / rate
    return {
        "geometry": {"nx": 1, "ny": 1},
        "model": dict(model),
        "loading": {"type": "stretch", "rate": rate, "ratio": ratio},
        "time": {"t_end": t_stop + t_relax, "dt": dt},
        "output": {"interval": 0, "checkpoint_interval": 0},
    }


def cases(fast: bool = False, schemes: tuple[str, ...] = ("midpoint",)) -> list[Case]:
    """The suite's cases; ``fast``: one or two per group, shorter (the test subset)."""
    out: list[Case] = []
    ratios, rates, dts = (
        ((20.0,), (50.0,), (0.1,)) if fast else ((5.0, 10.0, 20.0), (1.0, 10.0, 50.0), (0.01, 0.1, 1.0))
    )
    for a, lam, dt, scheme in itertools.product(ratios, rates, dts, schemes):
        raw = _stretch_raw(lam, a, dt, 2.0)
        raw["time"]["scheme"] = scheme
        out.append(Case("stretch", f"a={a:g} lam={lam:g} dt={dt:g} {scheme}", raw, {"rate": lam, "ratio": a}))
    g_c = shape_threshold()
    for f in (1.1,) if fast else (0.9, 1.1):
        side = "above" if f < 1 else "below"  # gamma0 < 0: a larger factor is further below
        raw = _stretch_raw(1.0, 5.0, 0.1, 5.0 if fast else 20.0, gamma0=f * g_c)
        out.append(
            Case("shape", f"gamma0 = {f:g} x threshold ({side})", raw, {"rate": 1.0, "ratio": 5.0, "gamma0": f * g_c})
        )
    g_a = area_threshold()
    for f in (1.1,) if fast else (0.9, 1.1):
        side = "below" if f < 1 else "above"
        g0 = f * g_a
        raw = _stretch_raw(
            1.0,
            1.2,
            0.02 if fast else 0.01,
            2.0 if fast else 10.0,
            incompressible=False,
            K=K_AREA,
            A0=rest_area_A0(g0),
            gamma0=g0,
            eta_bulk=1.0,
        )
        out.append(Case("area", f"gamma0 = {f:g} x threshold ({side})", raw))
    for zq, z2 in [(0.5, 1.0)] if fast else [(0.5, 1.0), (0.5, -1.0), (-0.5, 1.0), (-0.5, -1.0)]:
        raw = {
            "geometry": {"nx": 4, "ny": 4},
            "model": {"dmu": 1.0, "zetaQ": zq, "zeta2": z2},
            "signal": {"phi": math.pi / 2},
            "boundary": [{"name": "left", "type": "velocity", "value": [0.0, 0.0]}],  # the rest free
            "time": {"t_end": 1.0 if fast else 3.0, "dt": 0.05},
            "output": {"interval": 0, "checkpoint_interval": 0},
        }
        kind = "extensile" if z2 > 0 else "contractile"
        out.append(Case("active", f"zetaQ={zq:+g} zeta2={z2:+g} ({kind})", raw))
    return out + input_cases()


def input_cases() -> list[Case]:
    """Bad inputs that must be refused by name before any step, and the oblique CE on a 2 x 1 box."""
    base = _stretch_raw(1.0, 1.2, 0.05, 0.1)
    bad: list[tuple[str, str, str, Any]] = [
        ("eta = 9**9**9", "model", "eta", "9**9**9"),
        ("loading.rate = inf", "loading", "rate", math.inf),
        ("time.t_end = inf", "time", "t_end", math.inf),
        ("energy = os:system", "model", "energy", "os:system"),
        ("mu1 = 0.5 != mu2", "model", "mu1", 0.5),
    ]
    patterns = {
        "eta": r"'model\.eta' = '9\*\*9\*\*9'.*OverflowError",
        "rate": r"'loading\.rate' = inf: must be a finite number",
        "t_end": r"'time\.t_end' = inf: must be a finite number",
        "energy": r"model\.energy = 'os:system'.*TypeError",
        "mu1": r"'model\.mu1' = 0\.5 != 'model\.mu2' = 0\.0: Onsager reciprocity",
    }
    out = []
    for name, section, key, value in bad:
        raw = json.loads(json.dumps(base))
        raw.setdefault(section, {})[key] = value
        out.append(Case("input", name, raw, refusal=patterns[key]))
    raw = json.loads(json.dumps(base))
    raw["loading"] = {"type": "none"}
    raw["boundary"] = [{"name": "right", "type": "velocity", "value": ["x + 1e308 * 10", 0.0]}]
    out.append(Case("input", "boundary value x + 1e308 * 10", raw, refusal=r"boundary\[0\].*overflows"))
    ce = {
        "geometry": {"length": 2.0, "height": 1.0, "nx": 4, "ny": 2},
        "model": {"dmu": 1.0, "zetaQ": -0.5, "betaQ": 0.05, "nu1": 0.1, "eta": 5.0},
        "signal": {"phi": 0.7},
        "loading": {"type": "contraction_elongation"},
        "time": {"t_end": 8.0, "dt": 0.4},
        "output": {"interval": 0, "checkpoint_interval": 0},
    }
    out.append(Case("input", "CE 2 x 1 box, phi = 0.7: 2D = uniform", ce, uniform=True))
    return out


def failure_name(message: str) -> str:
    """A short name for a named failure's message."""
    if message.startswith("Newton (SNES) did not converge ("):
        return "Newton: " + message.split("(", 2)[2].split(":")[0].split(";")[0]
    for key, name in (("positive-definiteness", "M not SPD"), ("NaN or Inf", "NaN/Inf"), ("inverted", "inverted cell")):
        if key in message:
            return name
    return "error"


def _simulate(raw: dict[str, Any], out: Path) -> tuple[str, str, str]:
    """Run the scene; (outcome, message, violation): a named failure is an outcome, an unnamed one a violation."""
    from epimech.errors import EpimechError
    from epimech.run.fem.simulation import Simulation
    from epimech.run.output.checkpoint import RunInterrupted
    from epimech.scene.schema import load_scene

    try:
        Simulation(load_scene(raw=raw)).run(out, force=True, progress=False)
    except RunInterrupted:
        raise  # SIGTERM/SIGINT stop the suite, not just this case
    except EpimechError as e:
        return failure_name(str(e)), str(e), ""
    except Exception as e:  # noqa: BLE001 - an unnamed failure is what the suite looks for
        message = f"{type(e).__name__}: {e}"
        return "unnamed exception", message, message
    return "completed", "", ""


def _error_c(case: Case, s: dict[str, np.ndarray]) -> float | None:
    """Largest |c - c_exact| against the stretch closed form (Eq. 18), where the case has one."""
    from epimech.analysis.closed_forms import stretch_c
    from epimech.physics.parameters import DEFAULTS

    if case.reference is None or len(s["t"]) < 2:
        return None
    p = {**DEFAULTS, **{k: v for k, v in case.reference.items() if k in DEFAULTS}}
    ref = stretch_c(s["t"], p, case.reference["rate"], case.reference["ratio"])
    return float(np.max(np.abs(s["c"] - ref)))


#: The measurements of a run that stopped before its first row.
_NO_SERIES: dict[str, Any] = {
    "spd": False,
    "min_eig_M": math.nan,
    "c_max": math.nan,
    "area_change": math.nan,
    "t_reached": 0.0,
    "steps": 0,
    "newton_iterations": 0,
    "max_newton_per_step": 0,
    "cutbacks": 0,
    "error_c": None,
}


def run_case(case: Case, formulation: str, work: Path) -> Outcome:
    import h5py

    raw = json.loads(json.dumps(case.raw))
    raw["model"]["formulation"] = formulation
    slug = "".join(ch if ch.isalnum() or ch in ".=-" else "_" for ch in case.name)
    out = work / f"{case.group}-{slug}-{formulation}"
    t0 = time.perf_counter()
    outcome, message, violation = _simulate(raw, out)
    wall = time.perf_counter() - t0
    if case.refusal:  # bad input: the named refusal is the expected outcome
        if outcome == "completed":
            violation = "bad input accepted"
        elif not re.search(case.refusal, message):
            violation = violation or f"refused, but not as expected ({case.refusal!r})"
        head = {"group": case.group, "case": case.name, "formulation": formulation, "scheme": "-", "dt": 0.0}
        return Outcome(**head, outcome="refused", message=message, wall_time=wall, **_NO_SERIES, violation=violation)
    head = {
        "group": case.group,
        "case": case.name,
        "formulation": formulation,
        "scheme": raw["time"].get("scheme", "midpoint"),
        "dt": raw["time"]["dt"],
        "outcome": outcome,
        "message": message,
        "wall_time": wall,
    }
    if not (out / "series.h5").is_file():  # stopped before its first row (a setup error)
        return Outcome(**head, **_NO_SERIES, violation=violation or f"no series.h5: {message}")
    with h5py.File(out / "series.h5", "r") as f:
        s = {k: f[k][...] for k in f if isinstance(f[k], h5py.Dataset)}
    lam = s["min_eig_M"]
    spd = bool(np.all(lam > 0))
    finite = all(np.all(np.isfinite(s[k])) for k in ("c", "M", "min_eig_M", "area"))
    if outcome == "completed" and not (spd and finite):
        violation = "completed with " + ("a non-finite value" if not finite else "an indefinite M")
    its = s["newton_iterations"][1:]
    diff = _diff_uniform(raw, s, work / f"{case.group}-{slug}-{formulation}-uniform") if case.uniform else None
    if diff is not None and not diff < 1e-8:
        violation = violation or f"2D differs from the uniform run by {diff:.2e}"
    return Outcome(
        **head,
        spd=spd,
        min_eig_M=float(np.min(lam)),
        c_max=float(np.nanmax(s["c"])),
        area_change=float(s["area"][-1] / s["area"][0] - 1.0),
        t_reached=float(s["t"][-1]),
        steps=len(s["t"]) - 1,
        newton_iterations=int(its.sum()),
        max_newton_per_step=int(its.max(initial=0)),
        cutbacks=int(s["cutbacks"].sum()),
        error_c=_error_c(case, s),
        violation=violation,
        diff_uniform=diff,
    )


def _diff_uniform(raw: dict[str, Any], s: dict[str, np.ndarray], out: Path) -> float:
    """max |2D - uniform| over theta and the rotation rate L_xy - L_yx of the same scene run with
    solver.kind = uniform (which rotates neither; its state ignores model.formulation, so c and M
    differ from a log-formulation 2D run by the time discretisation, docs/robustness.md)."""
    import h5py

    from epimech.run.runner import run_loaded
    from epimech.scene.schema import load_scene

    from mpi4py import MPI

    raw = {**raw, "solver": {"kind": "uniform"}}
    run_loaded(load_scene(raw=raw), out, force=True, progress=False, comm=MPI.COMM_SELF, quiet=True)
    with h5py.File(out / "series.h5", "r") as f:
        u = {k: f[k][...] for k in ("theta", "grad_v")}
    if len(u["theta"]) != len(s["theta"]):
        return math.inf

    def rotation(g: np.ndarray) -> np.ndarray:
        return g[:, 0, 1] - g[:, 1, 0]

    return max(
        float(np.max(np.abs(s["theta"] - u["theta"]))),
        float(np.max(np.abs(rotation(s["grad_v"]) - rotation(u["grad_v"])))),
    )


def markdown(outcomes: list[Outcome]) -> str:
    head = (
        "| group | case | formulation | outcome | SPD | min eig M | max c | area change | t reached | steps "
        "| Newton its (max/step) | cut-backs | max error in c | max diff. to uniform |"
    )
    lines = [head, "|" + "---|" * 14]
    for o in outcomes:
        err = "" if o.error_c is None else f"{o.error_c:.2e}"
        uni = "" if o.diff_uniform is None else f"{o.diff_uniform:.2e}"
        lines.append(
            f"| {o.group} | {o.case} | {o.formulation} | {o.outcome}{' **VIOLATION**' if o.violation else ''} "
            f"| {'yes' if o.spd else 'no'} | {o.min_eig_M:.3e} | {o.c_max:.3f} | {o.area_change:+.2e} "
            f"| {o.t_reached:.4g} | {o.steps} "
            f"| {o.newton_iterations} ({o.max_newton_per_step}) | {o.cutbacks} | {err} | {uni} |"
        )
    return "\n".join(lines) + "\n"


def _median_max(errors: list[float]) -> str:
    return f"{np.median(errors):.2e} / {np.max(errors):.2e}" if errors else "-"


def summary_markdown(outcomes: list[Outcome]) -> str:
    """Direct vs log: outcomes per formulation, and the stretch group's errors per scheme and dt."""
    lines = [
        "| formulation | runs | completed | stopped (named failures) | completed runs all SPD | Newton its | "
        "cut-backs |",
        "|---|---|---|---|---|---|---|",
    ]
    for form in ("direct", "log"):
        rows = [o for o in outcomes if o.formulation == form]
        done = [o for o in rows if o.outcome == "completed"]
        fails: dict[str, int] = {}
        for o in rows:
            if o.outcome != "completed":
                fails[o.outcome] = fails.get(o.outcome, 0) + 1
        failed = ", ".join(f"{n} {k}" for k, n in sorted(fails.items())) or "none"
        lines.append(
            f"| {form} | {len(rows)} | {len(done)} | {failed} | {all(o.spd for o in done)} "
            f"| {sum(o.newton_iterations for o in rows)} | {sum(o.cutbacks for o in rows)} |"
        )
    lines += [
        "",
        "Stretch group, error in c against the reduced equation (max over time; median and max over "
        "a and lambda of the runs that completed with both formulations; 'failed' counts runs that "
        "stopped):",
        "",
        "| scheme | dt/tau_r | direct: median / max error | log: median / max error | failed direct / log |",
        "|---|---|---|---|---|",
    ]
    st = [o for o in outcomes if o.group == "stretch"]
    for scheme in dict.fromkeys(o.scheme for o in st):
        for dt in sorted({o.dt for o in st}):
            pair: dict[str, dict[str, Outcome]] = {}
            for o in st:
                if o.scheme == scheme and o.dt == dt:
                    pair.setdefault(o.case, {})[o.formulation] = o
            both = [v for v in pair.values() if len(v) == 2 and all(x.outcome == "completed" for x in v.values())]
            nf = {f: sum(1 for v in pair.values() if f in v and v[f].outcome != "completed") for f in ("direct", "log")}

            stat = {f: _median_max([v[f].error_c for v in both]) for f in ("direct", "log")}
            lines.append(f"| {scheme} | {dt:g} | {stat['direct']} | {stat['log']} | {nf['direct']} / {nf['log']} |")
    return "\n".join(lines) + "\n"


def write_tables(outcomes: list[Outcome], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    rows = [asdict(o) for o in outcomes]
    (out / "stress_suite.json").write_text(json.dumps(rows, indent=1) + "\n")
    with open(out / "stress_suite.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (out / "stress_suite.md").write_text(
        "# Stress-test suite: outcomes\n\nGenerated by `benchmarks/stress_suite.py` "
        "(see docs/robustness.md).\n\n## Summary\n\n"
        + summary_markdown(outcomes)
        + "\n## All runs\n\n"
        + markdown(outcomes)
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="the fast subset (the one the tests run)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "stress_suite")
    ap.add_argument("--work", type=Path, default=ROOT / "build" / "stress_suite")
    ap.add_argument("--schemes", default="midpoint", help="comma-separated time schemes for the stretch group")
    ap.add_argument("--only", default="", help="run only cases whose group/name contains this")
    ap.add_argument(
        "--tables-from",
        type=Path,
        default=None,
        metavar="JSON",
        help="only rewrite the tables in --out from an earlier run's stress_suite.json",
    )
    args = ap.parse_args(argv)
    if args.tables_from is not None:
        write_tables([Outcome(**r) for r in json.loads(args.tables_from.read_text())], args.out)
        return 0
    import logging

    logging.getLogger("epimech").setLevel(logging.ERROR)
    shutil.rmtree(args.work, ignore_errors=True)  # the suite's own scratch runs
    todo = [c for c in cases(args.fast, tuple(args.schemes.split(","))) if args.only in f"{c.group} {c.name}"]
    outcomes = []
    t0 = time.perf_counter()
    for i, (case, form) in enumerate(itertools.product(todo, ("direct", "log"))):
        o = run_case(case, form, args.work)
        outcomes.append(o)
        print(
            f"[{i + 1}/{2 * len(todo)} {time.perf_counter() - t0:6.0f} s] {o.group:8s} {o.case:38s} {form:6s} "
            f"{o.outcome:28s} min eig {o.min_eig_M:.2e}  err {o.error_c if o.error_c is not None else '-'}",
            file=sys.stderr,
            flush=True,
        )
    write_tables(outcomes, args.out)
    bad = [o for o in outcomes if o.violation]
    print(
        f"{len(outcomes)} runs in {time.perf_counter() - t0:.0f} s; {len(bad)} violation(s); tables in {args.out}",
        file=sys.stderr,
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
