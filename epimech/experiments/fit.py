"""Bounded least squares of scene parameters against measured curves (scipy.optimize.least_squares).

:class:`RunEvaluator` is the one place the model is evaluated: the scene (``fit.scene`` +
``fit.set``) with the parameter values as overrides, run by the run layer's solver for
``solver.kind`` (the uniform path for "uniform", batched in memory; the 2D path,
collectively on the communicator, for "fem"), its steps ending exactly on the data times
(``time.breakpoints``) where the data are no denser than the scene's steps, and the observables
taken from the run's rows there; a data time between two step ends (denser data) is linear
between those two rows (:func:`data_stops`), so an evaluation takes about one step per dt however
many rows the data have. :meth:`RunEvaluator.many` evaluates several
parameter vectors (the finite-difference Jacobian's columns) in one batch.

The residuals are r_ij = (m_j(t_i; x) - y_ij) / sigma_ij. Where the data give no sigma_<obs>, the
uncertainty of observable j is estimated from the residuals of the fit,
sigma_j^2 = SS_j / (n_j (1 - p / n)) (p parameters, n points, n_j of them of observable j); with
more than one observable the fit is repeated with the new sigmas until they reach a fixed point
(:func:`fit_weighted`), so that the parameters, chi2, standard errors and profiles all belong to
the same weights. Standard errors and correlations come from the covariance (J^T J)^-1 of the
weighted residuals at the optimum, on the rank of J (:func:`uncertainty`): a parameter the data do
not determine has none.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from scipy.optimize import least_squares

from epimech.errors import EpimechError
from epimech.experiments.fit_file import FitSpec
from epimech.run.collective import on_root
from epimech.run.runner import make_run
from epimech.run.uniform.batch import batch_key
from epimech.run.uniform.memory import uniform_series
from epimech.scene import Scene

from mpi4py import MPI

log = logging.getLogger(__name__)

#: A parameter vector (in the order of the fit's parameters).
Params = Sequence[float] | np.ndarray

#: Relative step of the forward-difference Jacobian (the runs are smooth in the parameters to
#: Newton tolerance: fixed steps, breakpoints at fixed times).
FD_STEP = 1e-6

#: Singular values of the column-scaled weighted Jacobian below this times the largest are taken
#: as zero (100 FD_STEP: above the forward differences' own relative error, ~FD_STEP).
RANK_RTOL = 1e-4

#: The estimated sigmas are at their fixed point when refitting changes them by at most this
#: (relative; their own statistical uncertainty is ~ 1 / sqrt(2 n_j)), within MAX_WEIGHT_FITS fits.
WEIGHT_RTOL = 1e-4
MAX_WEIGHT_FITS = 10


class EvaluationError(EpimechError, RuntimeError):
    """A run of the fitted scene failed at some parameter values; the message names them."""


def _toml_list(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def read_series(path: Path, comm: MPI.Comm) -> dict[str, np.ndarray]:
    """series.h5 as arrays by dataset path, read on rank 0 for every rank (an error on every rank too)."""

    def read() -> dict[str, np.ndarray]:
        data: dict[str, np.ndarray] = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda k, d: data.__setitem__(k, d[...]) if isinstance(d, h5py.Dataset) else None)
        return data

    return on_root(comm, read)


class RunEvaluator:
    """The observables of the fitted scene at the data times, for parameter vectors x."""

    def __init__(self, spec: FitSpec, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
        self.spec, self.comm = spec, comm
        base = spec.load_scene(())
        t = spec.data.t
        self.t_end = float(t.max()) if t.max() > 0 else base.time.t_end
        stops = sorted({*base.time.breakpoints, *data_stops(t, base.time.dt, self.t_end)})
        self.fixed = [
            f"time.t_end={self.t_end!r}",
            "time.steady_tol=0.0",
            f"time.breakpoints={_toml_list(stops)}",
            "output.interval=0",
            "output.checkpoint_interval=0",
        ]
        self.cache: dict[Any, Any] = {}  # compiled uniform problems, reused by every evaluation
        self.evaluations = 0
        self.steps = 0  # steps of every evaluation's run (the work per evaluation)
        self._memo: dict[tuple[float, ...], np.ndarray] = {}
        self.scratch = Path(on_root(comm, lambda: tempfile.mkdtemp(prefix="epimech-fit-")))

    def scene(self, x: Params, extra: Sequence[str] = ()) -> Scene:
        return self.spec.load_scene([*self.fixed, *self.spec.parameter_overrides(x), *extra])

    def _failed(self, x: Params, why: object) -> EvaluationError:
        values = ", ".join(f"{k} = {v:.6g}" for k, v in zip(self.spec.keys, x, strict=True))
        return EvaluationError(f"the run at {values} failed: {why}")

    def _run(self, x: Params, out: Path, series: bool, observers: Sequence[Any] = ()) -> None:
        scene = self.scene(x, [f"output.series={'true' if series else 'false'}"])
        try:
            with make_run(scene, self.comm, self.cache) as run:  # torn down on every rank when it ends
                run.run(out, force=True, progress=False, quiet=True, observers=observers)
        except EpimechError as e:
            raise self._failed(x, e) from None

    def run(self, x: Params, out: Path) -> dict[str, np.ndarray]:
        """Run the scene at ``x`` into the run directory ``out`` (replaced); its whole series.h5."""
        self._run(x, out, series=True)
        return read_series(out / "series.h5", self.comm)

    def observe(self, x: Params) -> dict[str, np.ndarray]:
        """The series rows of a run at ``x`` (t = 0 and every step), kept in memory (no series.h5):
        the run's own row (:meth:`~epimech.run.stepping.solver.RunSolver.row`) taken by an observer as each
        step ends."""
        rows: list[dict[str, Any]] = []

        def record(run: Any, t: float, step: int) -> None:
            rows.append(run.row(t, 0.0, t, 0, 0, solved=step > 0))

        self._run(x, self.scratch / "run", series=False, observers=[record])
        table = {k: np.asarray([r[k] for r in rows]) for k in rows[0]} if rows else {}
        return self.comm.bcast(table if self.comm.rank == 0 else None, root=0)

    def __call__(self, x: Params) -> np.ndarray:
        """(n, k) observables at the data times (each x evaluated once)."""
        return self.many([x])[0]

    def many(self, X: Sequence[Params]) -> list[np.ndarray]:
        """The observables at several parameter vectors, each evaluated once: uniform scenes in one
        batch in memory (:func:`epimech.run.uniform.memory.uniform_series`), any other scene one run each."""
        keys = [tuple(float(v) for v in x) for x in X]
        todo = [k for k in dict.fromkeys(keys) if k not in self._memo]
        scenes = [self.scene(k, ["output.series=false"]) for k in todo]
        if scenes and all(batch_key(s) is not None for s in scenes):
            for k, r in zip(todo, uniform_series(scenes, None, self.cache), strict=True):
                self.evaluations += 1
                if r["error"]:
                    raise self._failed(k, r["error"])
                self._keep(k, r["series"])
        else:
            for k in todo:
                self.evaluations += 1
                self._keep(k, self.observe(k))
        return [self._memo[k] for k in keys]

    def _keep(self, k: tuple[float, ...], series: dict[str, np.ndarray]) -> None:
        self.steps += len(series["t"]) - 1
        self._memo[k] = self._observables(series)

    def _observables(self, series: dict[str, np.ndarray]) -> np.ndarray:
        """(n, k) observables at the data times from a run's series (t = 0 and every step): a step's
        own row where it ends on the data time (to 1e-9), else linear between the two steps about
        it (see :func:`data_stops`); a non-finite one is an error."""
        t_data, t = self.spec.data.t, series["t"]
        lo, hi, w = bracket(t, t_data)
        at_steps = np.column_stack([o.values(series, np.arange(len(t))) for o in self.spec.observables])
        m = at_steps[lo] + w[:, None] * (at_steps[hi] - at_steps[lo])
        if not np.all(np.isfinite(m)):
            i, j = np.argwhere(~np.isfinite(m))[0]
            raise EvaluationError(
                f"observable '{self.spec.observables[j].name}' is {m[i, j]} at the data time t = "
                f"{t_data[i]}" + (" (a stress or rate belongs to a step: none at t = 0)" if i == 0 else "")
            )
        return m

    def close(self) -> None:
        if self.comm.rank == 0:
            shutil.rmtree(self.scratch, ignore_errors=True)


def data_stops(t: np.ndarray, dt: float, t_end: float) -> list[float]:
    """The data times in (0, t_end) that the run's steps end on: the first, then each one after
    which the next data time (or t_end) is more than ``dt`` (the scene's step) beyond the last one
    kept. Data no denser than the steps are all kept (each row is a step's own); denser data are
    kept about one per dt (one step each), not one per row."""
    inside = [float(x) for x in t if 0.0 < x < t_end]
    kept = inside[:1]
    for i in range(1, len(inside)):
        after = inside[i + 1] if i + 1 < len(inside) else t_end
        if after - kept[-1] > dt * (1.0 + 1e-9):
            kept.append(inside[i])
    return kept


def bracket(t: np.ndarray, t_data: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, w): the value at each data time is row[lo] + w (row[hi] - row[lo]) of rows at the
    step times ``t`` (sorted): lo = hi, w = 0 where a step ends on the data time (to 1e-9)."""
    tol = 1e-9 * np.maximum(1.0, np.abs(t_data))
    hi = np.searchsorted(t, t_data - tol)
    if np.any(hi >= len(t)):
        raise EvaluationError(f"the run ends at t = {t[-1]}, before the data time t = {t_data[hi >= len(t)][0]}")
    exact = np.abs(t[hi] - t_data) <= tol
    lo = np.where(exact, hi, hi - 1)
    w = np.where(exact, 0.0, t_data - t[lo]) / np.where(exact, 1.0, t[hi] - t[lo])
    return lo, hi, w


def fd_jacobian(
    f_many: Callable[[list[np.ndarray]], list[np.ndarray]],
    x: np.ndarray,
    f0: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> np.ndarray:
    """Forward differences, each column one evaluation (all passed to ``f_many`` at once); a step
    that would leave the bounds is taken the other way."""
    h = FD_STEP * np.maximum(np.abs(x), FD_STEP * (ub - lb))
    h = np.where(x + h > ub, -h, h)
    points = [x + h[k] * np.eye(len(x))[k] for k in range(len(x))]
    return np.column_stack([(fk - f0) / h[k] for k, fk in enumerate(f_many(points))])


@dataclass
class Weights:
    """sigma (n, k) of every data point and where it came from ('data' or 'estimated') per observable."""

    sigma: np.ndarray
    source: list[str]


@dataclass
class WeightFits:
    """The fixed point of the estimated weights: fits made, reached, the last relative change."""

    fits: int
    converged: bool
    change: float


@dataclass
class Uncertainty:
    """Standard errors and correlations of the parameters, which the data determine (a finite
    standard error) and the rank and singular values of the column-scaled weighted Jacobian."""

    standard_errors: np.ndarray
    correlation: np.ndarray
    identifiable: np.ndarray
    rank: int
    singular_values: np.ndarray


@dataclass
class FitResult:
    """The outcome of :func:`fit_parameters` (fit.json is written from it)."""

    status: str
    x: np.ndarray
    standard_errors: np.ndarray
    correlation: np.ndarray
    cost: float
    chi2: float
    evaluations: int
    message: str
    weights: Weights
    model: np.ndarray
    uncertainty: Uncertainty
    weight_fits: WeightFits
    not_identifiable: dict[str, str] = field(default_factory=dict)  # {key: why}: no finite standard error


class Residuals:
    """Weighted residuals r(x) = (m(x) - y) / sigma (flattened) and their Jacobian, of a subset of
    the parameters (the others held at ``x_full``)."""

    def __init__(self, ev: RunEvaluator, sigma: np.ndarray, free: Sequence[int], x_full: np.ndarray) -> None:
        self.ev, self.sigma, self.free, self.x_full = ev, sigma, list(free), np.asarray(x_full, dtype=float)
        self.y = ev.spec.data.y

    def full(self, z: np.ndarray) -> np.ndarray:
        x = self.x_full.copy()
        x[self.free] = z
        return x

    def _r(self, m: np.ndarray) -> np.ndarray:
        return ((m - self.y) / self.sigma).ravel()

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return self._r(self.ev(self.full(z)))

    def jac(self, z: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        def f_many(points: list[np.ndarray]) -> list[np.ndarray]:
            return [self._r(m) for m in self.ev.many([self.full(p) for p in points])]

        return fd_jacobian(f_many, np.asarray(z, dtype=float), self(z), lb, ub)


def solve(
    res: Residuals, z0: np.ndarray, lb: np.ndarray, ub: np.ndarray, max_nfev: int = 100, tol: float = 1e-10
) -> Any:
    """scipy's bounded trust-region least squares on ``res`` from ``z0`` (``tol``: on x, chi2 and the gradient)."""
    scale = np.maximum(np.abs(z0), 1e-3 * (ub - lb))
    return least_squares(
        res,
        np.clip(z0, lb, ub),
        jac=lambda z: res.jac(z, lb, ub),
        bounds=(lb, ub),
        x_scale=scale,
        method="trf",
        max_nfev=max_nfev,
        xtol=tol,
        ftol=tol,
        gtol=tol,
    )


def initial_weights(spec: FitSpec) -> Weights:
    """The data's sigma where given; elsewhere, for a start, the spread of each observable's data."""
    d = spec.data
    sigma = d.sigma.copy()
    source = []
    for j, given in enumerate(d.given_sigma):
        if not given:
            spread = float(np.std(d.y[:, j])) or float(np.max(np.abs(d.y[:, j]))) or 1.0
            sigma[:, j] = spread
        source.append("data" if given else "estimated")
    return Weights(sigma, source)


def estimated_weights(spec: FitSpec, model: np.ndarray, w: Weights) -> Weights:
    """sigma_j^2 = SS_j / (n_j (1 - p / n)) for the observables without data sigma."""
    d = spec.data
    n, p = d.y.size, len(spec.parameters)
    sigma = w.sigma.copy()
    for j, src in enumerate(w.source):
        if src == "estimated":
            ss = float(np.sum((model[:, j] - d.y[:, j]) ** 2))
            sigma[:, j] = max(np.sqrt(ss / (len(d.t) * (1.0 - p / n))), 1e-300)
    return Weights(sigma, w.source)


def weight_change(new: Weights, old: Weights) -> float:
    """The largest relative change of the estimated sigmas (0 when none is estimated)."""
    est = [j for j, src in enumerate(old.source) if src == "estimated"]
    return float(np.max(np.abs(new.sigma[:, est] / old.sigma[:, est] - 1.0))) if est else 0.0


def fit_weighted(spec: FitSpec, ev: RunEvaluator, lb: np.ndarray, ub: np.ndarray) -> tuple[Any, Weights, WeightFits]:
    """Least squares at the weights' fixed point: fit, re-estimate the sigmas to be estimated from
    its residuals, refit with them (from the last optimum), until they change by at most
    :data:`WEIGHT_RTOL`; the last fit's solution and the weights it used. One observable's sigma
    only scales chi2 (its optimum is that of any sigma): one fit, then its estimate."""
    x = np.array([p.initial for p in spec.parameters])
    w = initial_weights(spec)
    fits, change = 0, np.inf
    while True:
        sol = solve(Residuals(ev, w.sigma, range(len(x)), x), x, lb, ub)
        fits += 1
        if "estimated" not in w.source:
            return sol, w, WeightFits(fits, True, 0.0)
        new = estimated_weights(spec, ev(sol.x), w)
        if len(spec.observables) == 1:
            return sol, new, WeightFits(fits, True, 0.0)
        change = weight_change(new, w)
        if change <= WEIGHT_RTOL or fits == MAX_WEIGHT_FITS:
            break
        x, w = sol.x, new
    if change > WEIGHT_RTOL:
        log.warning(
            "the estimated sigmas did not reach a fixed point in %d fits (the last changed them by %.2g, "
            "tolerance %.2g): the parameters and standard errors are those of the last fit's weights",
            fits,
            change,
            WEIGHT_RTOL,
        )
    return sol, w, WeightFits(fits, change <= WEIGHT_RTOL, change)


def _rank(A: np.ndarray, floor: float) -> int:
    return int(np.sum(np.linalg.svd(A, compute_uv=False) > floor)) if A.shape[1] else 0


def uncertainty(J: np.ndarray) -> Uncertainty:
    """The covariance (J^T J)^-1 of the weighted residuals' Jacobian J, rank-aware.

    J's columns are scaled to unit length (a zero column stays zero) and its rank r is the number
    of singular values above :data:`RANK_RTOL` times the largest. Parameter k is identifiable when
    its column is not a combination of the others (dropping it lowers the rank): e_k is then in J's
    row space and its variance e_k^T (J^T J)^+ e_k (truncated to the r singular values) is that of
    the data. The others (a zero column, or parameters entering only through a sum or a product)
    have an infinite standard error and no correlation (NaN).
    """
    norms = np.linalg.norm(J, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    Js = J / scale
    _, s, Vt = np.linalg.svd(Js, full_matrices=False)
    floor = RANK_RTOL * (s[0] if s.size else 0.0)
    r = int(np.sum(s > floor))
    ok = np.array([_rank(np.delete(Js, k, axis=1), floor) < r for k in range(J.shape[1])], dtype=bool)
    cov = (Vt[:r].T / s[:r] ** 2) @ Vt[:r] / np.outer(scale, scale)
    se = np.where(ok, np.sqrt(np.maximum(np.diag(cov), 0.0)), np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.clip(cov / np.outer(se, se), -1.0, 1.0)
    corr[~(ok[:, None] & ok[None, :])] = np.nan
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(se, corr, ok, r, s)


def warn_not_identifiable(spec: FitSpec, J: np.ndarray, u: Uncertainty) -> dict[str, str]:
    """Why each parameter without a finite standard error has none {key: reason}; logged as a warning."""
    zero = ~np.any(J != 0.0, axis=0)
    tied = [p.key for k, p in enumerate(spec.parameters) if not (u.identifiable[k] or zero[k])]
    combination = (
        f"it enters the observables only in combinations of {', '.join(tied)} (the weighted Jacobian "
        f"has rank {u.rank} for {len(spec.parameters)} parameters)"
    )
    why = {
        p.key: "the fitted observables do not depend on it" if zero[k] else combination
        for k, p in enumerate(spec.parameters)
        if not u.identifiable[k]
    }
    for key, reason in why.items():
        log.warning("%s is not identifiable from these data: %s; it has no finite standard error", key, reason)
    return why


def fit_parameters(spec: FitSpec, ev: RunEvaluator) -> FitResult:
    """Bounded least squares from the initial values at the weights' fixed point (see the module doc)."""
    lb = np.array([p.min for p in spec.parameters])
    ub = np.array([p.max for p in spec.parameters])
    sol, w, fits = fit_weighted(spec, ev, lb, ub)
    x = sol.x
    res = Residuals(ev, w.sigma, range(len(x)), x)
    r = res(x)
    J = res.jac(x, lb, ub)
    u = uncertainty(J)
    message = str(sol.message)
    if not fits.converged:
        message += f"; the estimated sigmas did not reach a fixed point in {fits.fits} fits"
    return FitResult(
        status="converged" if sol.success else "failed",
        x=x,
        standard_errors=u.standard_errors,
        correlation=u.correlation,
        cost=0.5 * float(r @ r),
        chi2=float(r @ r),
        evaluations=ev.evaluations,
        message=message,
        weights=w,
        model=ev(x),
        uncertainty=u,
        weight_fits=fits,
        not_identifiable=warn_not_identifiable(spec, J, u),
    )
