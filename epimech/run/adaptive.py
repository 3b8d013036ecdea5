"""Adaptive time stepping: a local error estimate by Milne's device, step rejection, growth limits.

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

The error of a step is err = max over blocks of max|est| / (tol * max|y|) (max norms, reduced
over ranks); err <= 1 accepts the step. The next step is h * min(growth, max(shrink,
safety * err^(-1/(p+1)))), within [dt_min, dt_max]; a growth below 1.2 keeps dt, so that the
factorised Jacobian, kept while the scheme's coefficients are unchanged, serves several steps.
The first p steps (and the first p after a loading breakpoint, where the solution has a kink)
have no history to extrapolate: they are taken with the scene's initial dt and accepted
unchecked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from epimech.discretisation.schemes import ORDER, weights
from epimech.run.step_control import FixedStepControl, StateFunction, StepFailure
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


def corrector_error(scheme: str, h: float, h_prev: float | None, p: int) -> float:
    """Error of one step of ``scheme`` on y = (t - t_{n+1})^(p+1) (exact history; t_{n+1} = 0)."""

    def y(t: float) -> float:
        return t ** (p + 1)

    def dy(t: float) -> float:
        return (p + 1) * t**p

    if scheme == "midpoint":  # trapezoidal constant (see the module docstring)
        yc = y(-h) + 0.5 * h * (dy(-h) + dy(0.0))
    else:
        w = weights(scheme, h, h_prev)
        ym = y(-h - h_prev) if h_prev is not None else 0.0
        yc = (h * dy(0.0) - w.a0 * y(-h) - w.am * ym) / w.a1
    return 0.0 - yc


def predictor_error(past: Sequence[float], p: int) -> float:
    """Error of extrapolating y = (t - t_{n+1})^(p+1) from the times ``past`` (relative to t_{n+1} = 0)."""
    lw = extrapolation_weights(past, 0.0)
    return 0.0 - float(np.dot(lw, np.asarray(past, dtype=float) ** (p + 1)))


class AdaptiveStepControl(FixedStepControl):
    """Error-controlled steps for the scheme of order p (1: backward Euler, 2: BDF2, midpoint).

    A checkpoint keeps dt and the counters (``state``); a restart begins a new history (its first
    p steps are unchecked, as at the start).
    """

    state_keys = (*FixedStepControl.state_keys, "total_rejections")

    def __init__(
        self,
        scheme: str,
        dt: float,
        t_end: float,
        tolerance: float,
        comm: MPI.Comm,
        breakpoints: Sequence[float] = (),
        max_cutbacks: int = 6,
        dt_min: float = 1e-10,
        dt_max: float = math.inf,
        growth: float = 2.0,
        max_rejections: int = 10,
    ) -> None:
        super().__init__(dt, t_end, breakpoints, max_cutbacks)
        self.scheme = scheme
        self.order = ORDER[scheme]
        self.tolerance = tolerance
        self.comm = comm
        self.dt_min, self.dt_max = dt_min, dt_max
        self.growth = growth
        self.max_rejections = max_rejections
        self.dt = min(dt, dt_max)
        self.history: list[tuple[float, list[np.ndarray]]] = []  # accepted (t, state), newest last
        self._candidate: list[np.ndarray] | None = None
        self._next_dt = self.dt
        self.rejections = 0  # consecutive rejections of the current step
        self.errors: list[float] = []

    def start(self, t: float, state: StateFunction) -> None:
        self.history = [(t, [np.array(a, copy=True) for a in state()])]

    def _estimate(self, t1: float, y1: list[np.ndarray], h: float) -> float:
        """err = max_b max|est_b| / (tol max|y_b|) for the candidate y1 at t1 (collective)."""
        p = self.order
        past = self.history[-(p + 1) :]
        times = [tk - t1 for tk, _ in past]
        h_prev = past[-1][0] - past[-2][0] if len(past) > 1 else None
        cc = corrector_error(self.scheme, h, h_prev if self.scheme == "bdf2" else None, p)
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
        return float(max(e / (self.tolerance * max(s, 1e-300)) for e, s in pairs))

    def check(self, t: float, h: float, state: StateFunction) -> bool:
        y1 = [np.array(a, copy=True) for a in state()]
        self._candidate = y1
        p = self.order
        if len(self.history) < p + 1:  # no history yet: keep the initial dt
            self.last_error = None
            self._next_dt = self.dt
            return True
        err = self._estimate(t + h, y1, h)
        self.last_error = err
        factor = SAFETY * err ** (-1.0 / (p + 1)) if err > 0 else self.growth
        if err <= 1.0:
            factor = min(self.growth, max(SHRINK, factor))
            if 1.0 <= factor < HOLD:  # keep dt (and with it the factorised Jacobian)
                factor = 1.0
            self._next_dt = min(self.dt_max, h * factor)
            self.rejections = 0
            return True
        self.rejections += 1
        self.total_rejections += 1
        self.dt = h * min(1.0, max(SHRINK, factor))
        if self.rejections > self.max_rejections or self.dt < self.dt_min:
            raise StepFailure(
                f"error estimate {err:.3g} x time.tolerance at t = {t:.6g} after "
                f"{self.rejections} rejections (dt = {h:.3g}; time.dt_min = {self.dt_min:.3g})"
            )
        return False

    def reject(self, t: float, h: float, why: str) -> float:
        h_new = super().reject(t, h, why)
        if h_new < self.dt_min:
            raise StepFailure(f"{why} at t = {t:.6g}: dt = {h_new:.3g} would be below time.dt_min = {self.dt_min:.3g}")
        return h_new

    def accept(self, t: float, h: float) -> None:
        self.cuts = 0
        t1 = t + h
        candidate = self._candidate
        assert candidate is not None, "accept() follows check(), which stores the candidate state"
        if self.last_error is not None:
            self.errors.append(self.last_error)
        if self.at_breakpoint(t1):  # the solution has a kink: restart the history and the initial dt
            self.history = [(t1, candidate)]
            self.dt = self.dt_target
            return
        self.history = (self.history + [(t1, candidate)])[-(self.order + 2) :]
        self.dt = max(self._next_dt, self.dt_min)


def make_control(time: TimeConfig, scheme: str, breakpoints: Sequence[float], comm: MPI.Comm) -> FixedStepControl:
    """The step controller a scene's [time] section selects (``time.adaptive``)."""
    if not time.adaptive:
        return FixedStepControl(time.dt, time.t_end, breakpoints, time.max_cutbacks)
    return AdaptiveStepControl(
        scheme,
        time.dt,
        time.t_end,
        time.tolerance,
        comm,
        breakpoints,
        time.max_cutbacks,
        time.dt_min,
        time.dt_max,
        time.growth,
    )
