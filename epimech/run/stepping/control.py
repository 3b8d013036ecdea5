"""Time-step control of one run or of a batch of uniform points: which dt to try next, whether a
solved step is accepted, what to do on failure, when a run is done or steady.

Every run is a set of n points (n = 1 for a single run, 2D or uniform; a sweep's batch for many);
each point has its own t, dt, t_end, breakpoints and counters, held as arrays, and every method
takes the indices ``idx`` of the points it acts on. The fixed-step controller uses the scene's dt,
clipped so that t_end and the loading's breakpoints (e.g. the end of a stretch, where the loading
rate jumps) are hit exactly. A step whose Newton solve fails, or whose converged end state fails the
run's end-of-step checks (M not SPD, an inverted cell), is retried with dt/2, at most
``max_cutbacks`` times in a row; after a cut-back, dt grows back by 2x per accepted step. The
adaptive controller (:mod:`epimech.run.stepping.adaptive`) adds an error estimate.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from epimech.scene import TimeConfig

#: The candidate (or accepted) states of the points ``idx``, as blocks of arrays of shape (len(idx), k)
#: (M, and node positions on a moving mesh): what the adaptive error estimate compares.
StateFunction = Callable[[], Sequence[np.ndarray]]

#: Relative tolerance of time comparisons (t_end reached, a breakpoint hit, ahead).
T_RTOL = 1e-12


def run_breakpoints(loading_breakpoints: Sequence[float], time: TimeConfig) -> list[float]:
    """The breakpoints of a run: its loading's and ``time.breakpoints``."""
    return [*loading_breakpoints, *time.breakpoints]


class StepFailure(RuntimeError):
    """No acceptable step could be made; the message says why."""


class StepControl:
    """Fixed steps for n points, each with the [time] section of its scene and its breakpoints."""

    #: Arrays that change during a run (what a checkpoint must keep); the rest comes from the scene.
    state_keys: tuple[str, ...] = ("dt", "cuts", "total_cutbacks")
    #: Whether :meth:`check` can reject a solved step and :meth:`start` keeps a history (adaptive steps).
    judges = False

    def __init__(self, times: Sequence[TimeConfig], breakpoints: Sequence[Sequence[float]]) -> None:
        self.n = n = len(times)
        self.dt_target = np.array([tc.dt for tc in times], dtype=float)
        self.dt = self.dt_target.copy()
        self.t_end = np.array([tc.t_end for tc in times], dtype=float)
        self.max_cutbacks = np.array([tc.max_cutbacks for tc in times], dtype=int)
        self.steady_tol = np.array([tc.steady_tol for tc in times], dtype=float)
        bps = [sorted(b for b in set(pts) if 0.0 < b < tc.t_end) for tc, pts in zip(times, breakpoints, strict=True)]
        self.breakpoints = np.full((n, max([len(b) for b in bps] + [1])), np.inf)  # inf: padding, no breakpoint
        for i, b in enumerate(bps):
            self.breakpoints[i, : len(b)] = b
        self._breakpoints = bool(np.isfinite(self.breakpoints).any())
        self.steady_tests = bool((self.steady_tol > 0).any())  # whether any point stops at a steady state
        self.cuts = np.zeros(n, dtype=int)  # consecutive cut-backs of each point's current step
        self.total_cutbacks = np.zeros(n, dtype=int)
        self.total_rejections = np.zeros(n, dtype=int)  # steps rejected by an error estimate (adaptive)
        self.last_error = np.full(n, np.nan)  # the accepted step's error estimate / tolerance (adaptive)
        self.gave_up: dict[int, str] = {}  # point -> why :meth:`check` gave up on it (taken by the stepper)

    def done(self, idx: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Whether the points have reached their t_end."""
        return t >= self.t_end[idx] * (1.0 - T_RTOL)

    def propose(self, idx: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The next step size from t: dt, clipped to t_end and to the next breakpoint."""
        h = np.minimum(self.dt[idx], self.t_end[idx] - t)
        if not self._breakpoints:
            return h
        bps = self.breakpoints[idx]
        nxt = np.where(bps > (t * (1.0 + T_RTOL) + 1e-14)[:, None], bps, np.inf).min(axis=1)
        return np.where(np.isfinite(nxt) & (t + h > nxt * (1.0 + T_RTOL)), nxt - t, h)

    def at_breakpoint(self, idx: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Whether t is one of the point's breakpoints (where the loading rate jumps: multistep
        history across it is wrong, so a step from there starts afresh). The padding is none."""
        if not self._breakpoints:
            return np.zeros(len(idx), dtype=bool)
        bps = self.breakpoints[idx]
        hit = np.abs(bps - t[:, None]) <= T_RTOL * np.maximum(1.0, np.abs(bps))
        return (hit & np.isfinite(bps)).any(axis=1)

    def steady(self, idx: np.ndarray, t: np.ndarray, change: np.ndarray) -> np.ndarray:
        """The steady-state test of ``time.steady_tol``: every breakpoint behind and the step change
        max|M(t+h) - M(t)| / (h max|M|) below the tolerance."""
        if not self.steady_tests:
            return np.zeros(len(idx), dtype=bool)
        tol = self.steady_tol[idx]
        behind = (self.breakpoints[idx] <= t[:, None]) | np.isinf(self.breakpoints[idx])
        return (tol > 0) & behind.all(axis=1) & (change < tol)

    def start(self, idx: np.ndarray, t: np.ndarray, state: StateFunction) -> None:
        """The points start (again) at t from ``state()`` (used by controllers that keep a history)."""

    def check(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, state: StateFunction) -> np.ndarray:
        """Which converged steps of size h from t are accepted (all, at a fixed step)."""
        return np.ones(len(idx), dtype=bool)

    def reject(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, why: Sequence[str]) -> dict[int, str]:
        """Failed solves: dt/2 to retry with; the points that gave up after max_cutbacks, position in
        ``idx`` -> the message that names the cause, the time and dt."""
        over = self.cuts[idx] >= self.max_cutbacks[idx]
        failed = {
            int(j): f"{why[int(j)]} at t = {t[j]:.6g} with dt = {h[j]:.3g} after {self.cuts[idx[j]]} cut-backs"
            for j in np.flatnonzero(over)
        }
        keep = idx[~over]
        self.cuts[keep] += 1
        self.total_cutbacks[keep] += 1
        self.dt[keep] = h[~over] / 2.0
        return failed

    def accept(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray) -> None:
        """Steps of size h from t were accepted: dt grows back by 2x after a cut-back."""
        self.cuts[idx] = 0
        dt, target = self.dt[idx], self.dt_target[idx]
        if (dt < target).any():
            self.dt[idx] = np.where(dt < target, np.minimum(target, 2.0 * h), dt)

    def state(self, i: int = 0) -> dict[str, float | int]:
        """Point i's changing state, for a checkpoint."""
        return {k: getattr(self, k)[i].item() for k in self.state_keys}

    def restore(self, state: dict[str, float | int], i: int = 0) -> None:
        for k in self.state_keys:
            getattr(self, k)[i] = state[k]
