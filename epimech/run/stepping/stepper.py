"""The one place where a step is tried, judged, retried and accepted, for every run.

A :class:`System` is n points stepped together: a uniform batch (:class:`epimech.run.uniform.batch.
UniformBatch`, n points of a sweep or one single run) or a run with one scalar step (the 2D run, a
bare :class:`epimech.discretisation.problem.StepProblem`) through :class:`ScalarSystem`.
:func:`attempt_round` makes one attempt for each of the points ``idx``: propose dt (the controller
of :mod:`epimech.run.stepping.control`), solve, check the converged end state (M SPD, no inverted
cell; a failure is a cut-back like a failed solve), let the controller judge (an error estimate may
reject), cut back or accept. A point that is not accepted tries again in the next round with its new
dt, so every point takes exactly the attempts its single run takes. :func:`take_step` repeats rounds
for one point until its step is accepted.

The scheme's history (``dt_prev``) is dropped at a loading breakpoint: BDF2 then restarts with a
backward-Euler step, since its history would carry the motion before the kink on.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from epimech.discretisation.forms.schemes import WEIGHT_NAMES, Scheme
from epimech.run.stepping.control import StepControl, StepFailure

log = logging.getLogger(__name__)

ALPHA = WEIGHT_NAMES.index("alpha")
#: The indices of a run of one point.
ONE = np.zeros(1, dtype=int)


class Attempt(NamedTuple):
    """The outcome of one solve per point: converged, Newton iterations, why not (a reason's name)."""

    converged: np.ndarray
    iterations: np.ndarray
    detail: Sequence[str]


class System(Protocol):
    """n points stepped together; ``idx`` are point indices, t, h, dt_prev (NaN: none) and the
    scheme's weight rows (:meth:`Scheme.weight_rows`) are per point of ``idx``."""

    scheme: Scheme
    newton_label: str

    def attempt(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, dt_prev: np.ndarray, w: np.ndarray) -> Attempt: ...
    def check_step(self, idx: np.ndarray) -> dict[int, str]:
        """Position in ``idx`` -> why the solved (not yet accepted) end state is inadmissible."""
        ...

    def rollback(self, idx: np.ndarray) -> None: ...
    def state(self, idx: np.ndarray) -> Sequence[np.ndarray]:
        """The accepted states, as blocks of shape (len(idx), k)."""
        ...

    def step_state(self, idx: np.ndarray) -> Sequence[np.ndarray]:
        """The same for the steps just solved."""
        ...


@dataclass
class Round:
    """One attempt of each point of ``idx`` (arrays over idx; the step's values where ``accepted``)."""

    idx: np.ndarray
    h: np.ndarray
    t_eval: np.ndarray  # where the step's rates are evaluated, t + alpha h
    iterations: np.ndarray  # Newton iterations of this attempt
    accepted: np.ndarray  # bool
    cutbacks: np.ndarray  # failed solves of the accepted step
    t_new: np.ndarray  # t + h
    dt_prev_new: np.ndarray  # the history of the next step: h, NaN after a breakpoint
    failed: dict[int, str]  # position -> why the point gave up (StepFailure's message)


def attempt_round(system: System, control: StepControl, idx: np.ndarray, t: np.ndarray, dt_prev: np.ndarray) -> Round:
    """One attempt of the points ``idx`` from t (see the module docstring)."""
    h = control.propose(idx, t)
    w = system.scheme.weight_rows(h, dt_prev)
    res = system.attempt(idx, t, h, dt_prev, w)
    its = np.asarray(res.iterations, dtype=int)
    conv = np.asarray(res.converged, dtype=bool)
    if conv.all():  # the end-of-step checks of the solved steps
        why = system.check_step(idx)
    else:
        c = np.flatnonzero(conv)
        why = {int(c[j]): m for j, m in system.check_step(idx[c]).items()} if c.size else {}
        for j in np.flatnonzero(~conv):
            why[int(j)] = f"{system.newton_label} did not converge ({res.detail[int(j)]}; {its[j]} iterations)"
    accepted = np.ones(len(idx), dtype=bool)
    if why:
        accepted[list(why)] = False
    if control.judges:  # an error estimate (adaptive steps) may reject solved steps
        s = np.flatnonzero(accepted)
        accepted[s] = control.check(idx[s], t[s], h[s], lambda: system.step_state(idx[s]))
    failed: dict[int, str] = {}
    if control.gave_up:
        position = {int(i): j for j, i in enumerate(idx)}
        failed = {position[i]: msg for i, msg in control.gave_up.items()}
        control.gave_up.clear()
    everyone = accepted.all()
    if not everyone:
        system.rollback(idx[~accepted])
    if why:
        bad = np.array(sorted(why))
        gave_up = control.reject(idx[bad], t[bad], h[bad], [why[int(j)] for j in bad])
        failed |= {int(bad[k]): msg for k, msg in gave_up.items()}
    if not everyone:
        _log_retries(control, idx, t, h, accepted, why, failed)
    cutbacks = control.cuts[idx]
    if everyone:
        control.accept(idx, t, h)
    else:
        a = np.flatnonzero(accepted)
        control.accept(idx[a], t[a], h[a])
    t_new = t + h
    dt_prev_new = np.where(control.at_breakpoint(idx, t_new), np.nan, h)
    return Round(idx, h, t + w[:, ALPHA] * h, its, accepted, cutbacks, t_new, dt_prev_new, failed)


def _log_retries(
    control: StepControl,
    idx: np.ndarray,
    t: np.ndarray,
    h: np.ndarray,
    accepted: np.ndarray,
    why: dict[int, str],
    failed: dict[int, str],
) -> None:
    """A single run's log says why each attempt was retried (a batch's points at debug level)."""
    single = control.n == 1
    warn, info = (logging.WARNING, logging.INFO) if single else (logging.DEBUG, logging.DEBUG)
    if not log.isEnabledFor(min(warn, info)):
        return
    for j in map(int, np.flatnonzero(~accepted)):
        i = idx[j]
        if j in failed:
            continue
        if j in why:
            log.log(warn, "t = %.6g: %s with dt = %.3g; retrying with dt = %.3g", t[j], why[j], h[j], control.dt[i])
        else:
            log.log(
                info,
                "t = %.6g: step dt = %.3g rejected (error estimate %.3g x tolerance); retrying with dt = %.3g",
                t[j],
                h[j],
                control.last_error[i],
                control.dt[i],
            )


@dataclass
class Step:
    """One point's accepted step: its size, what it took and the history of the next step."""

    h: float
    t_eval: float
    iterations: int  # Newton iterations of the accepted solve
    total_iterations: int  # of every attempt of this step
    cutbacks: int  # failed solves of this step
    rejections: int  # solved attempts the error estimate rejected
    error: float | None  # the accepted error estimate / tolerance (adaptive control)
    dt_prev: float | None  # the next step's history: h, or None after a breakpoint


def take_step(system: System, control: StepControl, t: float, dt_prev: float | None, i: int = 0) -> Step:
    """Point i's step from t: rounds of :func:`attempt_round` until it is accepted; the system is
    left with the accepted solution, not yet advanced. Raises :class:`StepFailure`."""
    idx = ONE + i
    rejections0 = int(control.total_rejections[i])
    total = 0
    while True:
        r = attempt_round(system, control, idx, np.array([t]), np.array([np.nan if dt_prev is None else dt_prev]))
        total += int(r.iterations[0])
        if r.failed:
            raise StepFailure(r.failed[0])
        if r.accepted[0]:
            error = float(control.last_error[i])
            nxt = float(r.dt_prev_new[0])
            return Step(
                float(r.h[0]),
                float(r.t_eval[0]),
                int(r.iterations[0]),
                total,
                int(r.cutbacks[0]),
                int(control.total_rejections[i]) - rejections0,
                None if np.isnan(error) else error,
                None if np.isnan(nxt) else nxt,
            )


class ScalarStep(Protocol):
    """A run with one scalar step (the 2D run, a bare step problem)."""

    @property
    def scheme(self) -> Scheme: ...

    def attempt(self, t: float, h: float, dt_prev: float | None) -> Any: ...
    def rollback(self) -> None: ...
    def state(self) -> Sequence[np.ndarray]: ...
    def step_state(self) -> Sequence[np.ndarray]: ...


class ScalarSystem:
    """A run with one scalar step as the one-point :class:`System` of :func:`attempt_round`.

    ``before_solve(t_eval)`` runs before each attempt (the loading's time-dependent constants); the
    run's optional ``check_step()`` is its end-of-step check and ``newton_label`` names its solver.
    """

    def __init__(self, run: ScalarStep, before_solve: Callable[[float], None] | None = None) -> None:
        self.run = run
        self.scheme = run.scheme
        self.newton_label: str = getattr(run, "newton_label", "Newton (SNES)")
        self.before_solve = before_solve
        self._check: Callable[[], str | None] | None = getattr(run, "check_step", None)
        self.last: Any = None  # the last attempt's result (the accepted one after take_step)

    def attempt(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, dt_prev: np.ndarray, w: np.ndarray) -> Attempt:
        if self.before_solve is not None:
            self.before_solve(float(t[0] + w[0, ALPHA] * h[0]))
        prev = None if np.isnan(dt_prev[0]) else float(dt_prev[0])
        res = self.last = self.run.attempt(float(t[0]), float(h[0]), prev)
        detail = getattr(res, "detail", "") or f"reason {res.reason}"
        return Attempt(np.array([res.converged]), np.array([res.iterations]), [detail])

    def check_step(self, idx: np.ndarray) -> dict[int, str]:
        why = self._check() if self._check is not None else None
        return {0: why} if why else {}

    def rollback(self, idx: np.ndarray) -> None:
        self.run.rollback()

    def state(self, idx: np.ndarray) -> list[np.ndarray]:
        return one_point(self.run.state())

    def step_state(self, idx: np.ndarray) -> list[np.ndarray]:
        return one_point(self.run.step_state())


def one_point(arrays: Sequence[np.ndarray]) -> list[np.ndarray]:
    """A run's state arrays as the blocks of one point (shape (1, k)) that the controllers compare."""
    return [np.asarray(a).reshape(1, -1) for a in arrays]
