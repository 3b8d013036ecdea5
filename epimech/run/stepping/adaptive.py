"""Adaptive time stepping of a run or of each point of a batch: a local error estimate by Milne's
device, step rejection, growth limits.

The state y of a step is what the scheme integrates in time: the nodal values of M and, on a
moving mesh, the node positions (both follow the same multistep formula). After a converged
step, a predictor y_P extrapolates the last p + 1 accepted states (p the scheme's order) by a
polynomial of degree p to t_{n+1}. Both y_P and the corrector y_C (the solved step) are exact
for polynomials of degree p, and their errors on the next monomial are C_P h^{p+1} y^(p+1) and
C_C h^{p+1} y^(p+1), so the local error of the step is estimated as

    est = C_C / (C_P - C_C) (y_C - y_P)                                  (Milne's device)

with C_C, C_P evaluated for the actual (variable) step sizes by applying both formulas to
(t - t_{n+1})^{p+1}. For backward Euler and BDF2 (linear multistep methods) this is the leading
term of the local error for any smooth solution; the implicit midpoint rule is a Runge-Kutta
method whose local error has further elementary differentials, and the constant used is that of
the trapezoidal rule, which it equals on linear autonomous problems (-1/12; 1/24 on pure
quadrature, so the estimate is then conservative by 2).

(the constants come from the scheme: :meth:`epimech.discretisation.forms.schemes.Scheme.corrector_error`).
The error of a step is err = max over blocks of max|est| / (tol * max|y|) (max norms, reduced
over ranks); err <= 1 accepts the step. The next step is h * min(growth, max(shrink,
safety * err^(-1/(p+1)))), within [dt_min, dt_max]; a growth below 1.2 keeps dt, so that the
factorised Jacobian, kept while the scheme's coefficients are unchanged, serves several steps.
The first p steps (and the first p after a loading breakpoint, where the solution has a kink)
have no history to extrapolate: they are taken with the scene's initial dt and accepted
unchecked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from epimech.discretisation.forms.schemes import Scheme
from epimech.run.stepping.control import StateFunction, StepControl
from epimech.scene import TimeConfig

from mpi4py import MPI

SAFETY = 0.9
SHRINK = 0.2  # the largest cut of dt after a rejection
HOLD = 1.2  # growth below this keeps dt: the Jacobian (kept while dt is) outweighs a slightly longer step


def extrapolation_weights(times: Sequence[float], t: float) -> np.ndarray:
    """Lagrange weights l_k(t) of the polynomial through ``times`` (so that y(t) ~ sum l_k y_k)."""
    ts = np.asarray(times, dtype=float)
    w = np.ones(len(ts))
    for k in range(len(ts)):
        for j in range(len(ts)):
            if j != k:
                w[k] *= (t - ts[j]) / (ts[k] - ts[j])
    return w


def predictor_error(past: Sequence[float], p: int) -> float:
    """Error of extrapolating y = (t - t_{n+1})^(p+1) from the times ``past`` (relative to t_{n+1} = 0)."""
    lw = extrapolation_weights(past, 0.0)
    return 0.0 - float(np.dot(lw, np.asarray(past, dtype=float) ** (p + 1)))


History = list[tuple[float, list[np.ndarray]]]


class AdaptiveStepControl(StepControl):
    """Error-controlled steps for a scheme of order p (1: backward Euler, 2: BDF2, midpoint), per point.

    ``comm``: the ranks a point's state is distributed over (a 2D run; COMM_SELF for a batch). A
    checkpoint keeps dt and the counters (``state``); a restart begins a new history (its first p
    steps are unchecked, as at the start).
    """

    state_keys = (*StepControl.state_keys, "total_rejections")
    judges = True

    def __init__(
        self,
        scheme: Scheme,
        times: Sequence[TimeConfig],
        breakpoints: Sequence[Sequence[float]],
        comm: MPI.Comm,
        max_rejections: int = 10,
    ) -> None:
        super().__init__(times, breakpoints)
        self.scheme = scheme
        self.order = scheme.order
        self.tolerance = np.array([tc.tolerance for tc in times])
        self.dt_min = np.array([tc.dt_min for tc in times])
        self.dt_max = np.array([tc.dt_max for tc in times])
        self.growth = np.array([tc.growth for tc in times])
        self.comm = comm
        self.max_rejections = max_rejections
        self.dt = np.minimum(self.dt, self.dt_max)
        self.history: list[History] = [[] for _ in times]  # accepted (t, state) per point, newest last
        self._candidate: dict[int, list[np.ndarray]] = {}
        self._next_dt = self.dt.copy()
        self.rejections = np.zeros(self.n, dtype=int)  # consecutive rejections of each point's step

    def start(self, idx: np.ndarray, t: np.ndarray, state: StateFunction) -> None:
        y = state()
        for j, i in enumerate(idx):
            self.history[i] = [(float(t[j]), [np.array(b[j], copy=True) for b in y])]

    def _estimate(self, i: int, t1: float, y1: list[np.ndarray], h: float) -> float:
        """err = max_b max|est_b| / (tol max|y_b|) for point i's candidate y1 at t1 (collective)."""
        p = self.order
        past = self.history[i][-(p + 1) :]
        times = [tk - t1 for tk, _ in past]
        h_prev = past[-1][0] - past[-2][0] if len(past) > 1 else None
        cc = self.scheme.corrector_error(h, h_prev)
        cp = predictor_error(times, p)
        lw = extrapolation_weights(times, 0.0)
        ratio = cc / (cp - cc)
        local = []
        for b, yc in enumerate(y1):
            yp = sum(w * yk[b] for w, (_, yk) in zip(lw, past, strict=True))
            est = ratio * (yc - yp)
            local += [float(np.max(np.abs(est))) if est.size else 0.0, float(np.max(np.abs(yc))) if yc.size else 0.0]
        glob = np.empty(len(local))
        self.comm.Allreduce(np.array(local), glob, op=MPI.MAX)
        pairs = glob.reshape(-1, 2)  # (max|est_b|, max|y_b|) per block
        return float(max(e / (self.tolerance[i] * max(s, 1e-300)) for e, s in pairs))

    def check(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, state: StateFunction) -> np.ndarray:
        y = state()
        ok = np.ones(len(idx), dtype=bool)
        for j, i in enumerate(idx):
            y1 = [np.array(b[j], copy=True) for b in y]
            self._candidate[int(i)] = y1
            ok[j] = self._judge(int(i), float(t[j]), float(h[j]), y1)
        return ok

    def _judge(self, i: int, t: float, h: float, y1: list[np.ndarray]) -> bool:
        """Accept point i's step or set the smaller dt to retry with (failing after max_rejections)."""
        p = self.order
        if len(self.history[i]) < p + 1:  # no history yet: keep the initial dt
            self.last_error[i] = np.nan
            self._next_dt[i] = self.dt[i]
            return True
        err = self._estimate(i, t + h, y1, h)
        self.last_error[i] = err
        factor = SAFETY * err ** (-1.0 / (p + 1)) if err > 0 else self.growth[i]
        if err <= 1.0:
            factor = min(self.growth[i], max(SHRINK, factor))
            if 1.0 <= factor < HOLD:  # keep dt (and with it the factorised Jacobian)
                factor = 1.0
            self._next_dt[i] = min(self.dt_max[i], h * factor)
            self.rejections[i] = 0
            return True
        self.rejections[i] += 1
        self.total_rejections[i] += 1
        self.dt[i] = h * min(1.0, max(SHRINK, factor))
        if self.rejections[i] > self.max_rejections or self.dt[i] < self.dt_min[i]:
            self.gave_up[i] = (
                f"error estimate {err:.3g} x time.tolerance at t = {t:.6g} after "
                f"{self.rejections[i]} rejections (dt = {h:.3g}; time.dt_min = {self.dt_min[i]:.3g})"
            )
        return False

    def reject(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, why: Sequence[str]) -> dict[int, str]:
        failed = super().reject(idx, t, h, why)
        for j in np.flatnonzero(self.dt[idx] < self.dt_min[idx]):
            failed.setdefault(
                int(j),
                f"{why[int(j)]} at t = {t[j]:.6g}: dt = {self.dt[idx[j]]:.3g} would be below "
                f"time.dt_min = {self.dt_min[idx[j]]:.3g}",
            )
        return failed

    def accept(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray) -> None:
        self.cuts[idx] = 0
        t1 = t + h
        at_bp = self.at_breakpoint(idx, t1)
        for j, i in enumerate(idx):
            candidate = self._candidate.pop(int(i))
            if at_bp[j]:  # the solution has a kink: restart the history and the initial dt
                self.history[i] = [(float(t1[j]), candidate)]
                self.dt[i] = self.dt_target[i]
                continue
            self.history[i] = (self.history[i] + [(float(t1[j]), candidate)])[-(self.order + 2) :]
            self.dt[i] = max(self._next_dt[i], self.dt_min[i])


def make_control(
    scheme: Scheme, times: Sequence[TimeConfig], breakpoints: Sequence[Sequence[float]], comm: MPI.Comm
) -> StepControl:
    """The step controller of points whose [time] sections are ``times`` (all adaptive or none)."""
    adaptive = {tc.adaptive for tc in times}
    if len(adaptive) != 1:
        raise ValueError("the points of one step controller are all adaptive or all fixed-step")
    if adaptive == {True}:
        return AdaptiveStepControl(scheme, times, breakpoints, comm)
    return StepControl(times, breakpoints)
