"""``epimech fit``: run a fit file and write what it found.

DIR/fit.json: ``status`` ("converged" or "failed"), ``parameters``, ``standard_errors`` (null:
none finite), ``correlation`` (in the order of ``parameters``; null where a parameter has no
standard error), ``cost`` (1/2 chi2), ``chi2``, ``evaluations`` (runs, profiles included;
``fit_evaluations``: those of the fit alone), ``message``, ``identifiable`` {key: bool} and
``not_identifiable`` {key: why} (no finite standard error: :func:`~epimech.experiments.fit.uncertainty`;
or the profile's verdict: :mod:`~epimech.experiments.identifiability`), ``jacobian`` (rank,
singular values), ``weights`` (the estimated sigmas' fixed point: fits, converged, the last
relative change), ``profiles``, ``sigma`` (per observable: from the data or estimated), the data
and scene used.
DIR/fit.csv: t, and per observable the data, sigma, the fitted model and the residual.
DIR/fit.png: data with error bars, the fitted curve (every step of the run at the optimum),
residuals. DIR/profiles.png: Delta chi2 of each parameter's profile and the 95 % threshold.
DIR/run/: the run at the optimum (a normal run directory).

The fit file and data are validated before DIR is created; a run that fails during the fit ends
it with status "failed" and the message, and fit.json is still written.
"""

from __future__ import annotations

import csv
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from epimech.experiments.fit import (
    RANK_RTOL,
    WEIGHT_RTOL,
    EvaluationError,
    FitResult,
    RunEvaluator,
    fit_parameters,
)
from epimech.experiments.fit_file import FitSpec, load_fit
from epimech.experiments.identifiability import THRESHOLD, Profile, profiles
from epimech.run.collective import on_root
from epimech.run.output.writers import prepare_directory, write_json

from mpi4py import MPI

log = logging.getLogger(__name__)


def _finite_or_none(a: np.ndarray) -> Any:
    """A list (nested for a matrix) of the values, None where not finite (no standard error)."""
    return [_finite_or_none(v) for v in a] if np.ndim(a) else (float(a) if np.isfinite(a) else None)


def identifiability(res: FitResult, prof: dict[str, Profile]) -> dict[str, str]:
    """{key: why} of the parameters the data do not determine: no finite standard error (the
    Jacobian's rank), or a profile that says so."""
    why = dict(res.not_identifiable)
    for key, p in prof.items():
        if not p.identifiable:
            verdict = p.verdict.removeprefix("not identifiable: ")
            why[key] = f"{why[key]}; {verdict}" if key in why else verdict
    return why


def result_json(
    spec: FitSpec, res: FitResult | None, prof: dict[str, Profile], extra: dict[str, Any]
) -> dict[str, Any]:
    keys = list(spec.keys)
    why = identifiability(res, prof) if res else {}
    out: dict[str, Any] = {
        "status": res.status if res else "failed",
        "parameters": dict(zip(keys, res.x.tolist(), strict=True)) if res else {},
        "standard_errors": dict(zip(keys, _finite_or_none(res.standard_errors), strict=True)) if res else {},
        "correlation": _finite_or_none(res.correlation) if res else [],
        "cost": res.cost if res else None,
        "chi2": res.chi2 if res else None,
        "evaluations": res.evaluations if res else extra.get("evaluations", 0),
        "message": res.message if res else extra.get("message", ""),
        "identifiable": {k: k not in why for k in keys} if res else {},
        "not_identifiable": why,
        "jacobian": {
            "rank": res.uncertainty.rank,
            "singular_values": res.uncertainty.singular_values.tolist(),
            "rank_rtol": RANK_RTOL,
        }
        if res
        else {},
        "weights": {
            "fits": res.weight_fits.fits,
            "converged": res.weight_fits.converged,
            "change": res.weight_fits.change,
            "rtol": WEIGHT_RTOL,
        }
        if res
        else {},
        "profiles": {k: p.to_dict() for k, p in prof.items()},
        "data_points": int(spec.data.y.size),
        "sigma": {
            o.name: {"source": res.weights.source[j], "value": float(np.median(res.weights.sigma[:, j]))}
            for j, o in enumerate(spec.observables)
        }
        if res
        else {},
        "initial": {p.key: p.initial for p in spec.parameters},
        "bounds": {p.key: [p.min, p.max] for p in spec.parameters},
        "scene": str(spec.scene),
        "set": list(spec.overrides),
        "data": str(spec.data_path),
        "observables": [o.name for o in spec.observables],
    }
    return {**out, **{k: v for k, v in extra.items() if k not in out}}


def write_fit_csv(spec: FitSpec, res: FitResult, path: Path) -> None:
    names = [o.name for o in spec.observables]
    cols = ["t"] + [f"{n}_{what}" for n in names for what in ("data", "sigma", "model", "residual")]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for i, t in enumerate(spec.data.t):
            row: list[float] = [float(t)]
            for j in range(len(names)):
                y, s, m = spec.data.y[i, j], res.weights.sigma[i, j], res.model[i, j]
                row += [float(y), float(s), float(m), float((m - y) / s)]
            w.writerow(row)


def plot_fit(spec: FitSpec, res: FitResult, curve: tuple[np.ndarray, np.ndarray], path: Path) -> None:
    """Data with error bars and the fitted curve (top), normalised residuals (bottom), per observable."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(spec.observables)
    fig, axes = plt.subplots(2, k, figsize=(5.5 * k, 5.5), squeeze=False, height_ratios=(3, 1), sharex="col")
    t_run, m_run = curve
    label = ", ".join(
        f"{key} = {v:.4g} " + (f"+- {s:.2g}" if np.isfinite(s) else "(not identifiable)")
        for key, v, s in zip(spec.keys, res.x, res.standard_errors, strict=True)
    )
    for j, o in enumerate(spec.observables):
        top, bottom = axes[0, j], axes[1, j]
        top.errorbar(spec.data.t, spec.data.y[:, j], yerr=res.weights.sigma[:, j], fmt="o", ms=3, label="data")
        top.plot(t_run, m_run[:, j], "-", label="fit")
        top.set_ylabel(o.name)
        top.legend(fontsize=8)
        r = (res.model[:, j] - spec.data.y[:, j]) / res.weights.sigma[:, j]
        bottom.axhline(0.0, color="k", lw=0.8)
        bottom.plot(spec.data.t, r, "o", ms=3)
        bottom.set_ylabel("(model - data) / sigma")
        bottom.set_xlabel("t")
    fig.suptitle(f"{res.status}: {label}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_profiles(prof: dict[str, Profile], best: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(prof), figsize=(4.5 * len(prof), 3.8), squeeze=False)
    for ax, (key, p) in zip(axes[0], prof.items(), strict=True):
        top = min(max(1.05 * float(np.max(p.delta_chi2)), 1.5 * THRESHOLD), 6.0 * THRESHOLD)
        shown = np.minimum(p.delta_chi2, 0.97 * top)  # steeper points sit on the top edge (triangles)
        off = p.delta_chi2 > shown
        ax.plot(p.values, shown, "-", color="C0")
        for mask, mfc, label in ((~p.pinned, "C0", None), (p.pinned, "none", "another parameter at a bound")):
            for sel, marker in ((mask & ~off, "o"), (mask & off, "^")):
                if sel.any():
                    ax.plot(
                        p.values[sel],
                        shown[sel],
                        marker,
                        mfc=mfc,
                        color="C0",
                        label=label if marker == "o" or not (mask & ~off).any() else None,
                    )
        ax.axhline(THRESHOLD, color="r", ls="--", label="95 % threshold")
        ax.axvline(best[key], color="k", lw=0.8)
        ax.set_ylim(-0.05 * top, top)
        ax.set_xlabel(key)
        ax.set_ylabel("Delta chi2 (profile)")
        ax.set_title(p.verdict, fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fit_and_profile(
    spec: FitSpec, ev: RunEvaluator, identify: bool, extra: dict[str, Any]
) -> tuple[FitResult, dict[str, Profile]]:
    t0 = time.perf_counter()
    res = fit_parameters(spec, ev)
    extra.update({"fit_evaluations": ev.evaluations, "fit_wall_time": time.perf_counter() - t0})
    log.info(
        "fit %s after %d evaluations (%.3g s): %s", res.status, ev.evaluations, extra["fit_wall_time"], res.message
    )
    prof = profiles(spec, ev, res) if identify else {}
    res.evaluations = ev.evaluations
    return res, prof


def _outputs(spec: FitSpec, ev: RunEvaluator, res: FitResult, prof: dict[str, Profile], out: Path) -> None:
    """fit.csv, the run at the optimum (out/run), fit.png, profiles.png."""
    series = ev.run(res.x, out / "run")
    curve_rows = np.arange(len(series["t"]))
    curve = np.column_stack([o.values(series, curve_rows) for o in spec.observables])
    if ev.comm.rank == 0:
        write_fit_csv(spec, res, out / "fit.csv")
        plot_fit(spec, res, (series["t"], curve), out / "fit.png")
        if prof:
            plot_profiles(prof, dict(zip(spec.keys, res.x, strict=True)), out / "profiles.png")


def run_fit(
    path: Path, out: Path, *, comm: MPI.Comm = MPI.COMM_WORLD, force: bool = False, identify: bool = True
) -> dict[str, Any]:
    """Validate the fit file, fit, profile, write DIR (see the module doc); fit.json's content."""
    spec = on_root(comm, lambda: load_fit(path))  # every rank fits the same data
    ev = RunEvaluator(spec, comm)
    t0 = time.perf_counter()
    try:
        ev(np.array([p.initial for p in spec.parameters]))  # observables and data times checked before DIR
        prepare_directory(out, comm, force, marker="fit.json")
        res: FitResult | None = None
        prof: dict[str, Profile] = {}
        extra: dict[str, Any] = {"fit_file": str(path), "ranks": comm.size}
        try:
            res, prof = _fit_and_profile(spec, ev, identify, extra)
        except EvaluationError as e:
            extra.update({"message": str(e), "evaluations": ev.evaluations})
            log.error("fit failed: %s", e)
        extra["wall_time"] = time.perf_counter() - t0
        summary = result_json(spec, res, prof, extra)
        write_json(out / "fit.json", summary, comm)
        if res is not None:
            _outputs(spec, ev, res, prof, out)
    finally:
        ev.close()
    return summary
