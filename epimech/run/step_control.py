"""Time-step control: which dt to try next, whether a solved step is accepted, what to do on failure.

The fixed-step controller uses the scene's dt, clipped so that t_end and the loading's
breakpoints (e.g. the end of a stretch, where the loading rate jumps) are hit exactly. A step
whose Newton solve fails, or whose converged end state fails the run's end-of-step checks (M not
SPD, an inverted cell: ``check_step``), is retried with dt/2, at most ``max_cutbacks`` times in a
row; after a cut-back, dt grows back by 2x per accepted step. The adaptive controller
(:mod:`epimech.run.adaptive`) adds an error estimate to the same protocol.

:func:`take_step` is the one place where a step is tried, judged and retried; the time loops of
:mod:`epimech.run.loop` and of the verification drivers call it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from epimech.discretisation.schemes import weights

if TYPE_CHECKING:
    from epimech.discretisation.failures import StepResult

log = logging.getLogger(__name__)

#: The candidate end state of a step, as arrays of nodal values (M, and node positions on a moving mesh).
StateFunction = Callable[[], Sequence[np.ndarray]]


class StepFailure(RuntimeError):
    """No acceptable step could be made; the message says why."""


class FixedStepControl:
    def __init__(self, dt: float, t_end: float, breakpoints: Sequence[float] = (), max_cutbacks: int = 6) -> None:
        self.dt_target = dt
        self.dt = dt
        self.t_end = t_end
        self.breakpoints = sorted(b for b in breakpoints if 0.0 < b < t_end)
        self.max_cutbacks = max_cutbacks
        self.cuts = 0  # consecutive cut-backs of the current step
        self.total_cutbacks = 0
        self.total_rejections = 0  # steps rejected by an error estimate (adaptive control only)
        self.last_error: float | None = None  # the accepted step's error estimate / tolerance

    def done(self, t: float) -> bool:
        return t >= self.t_end * (1.0 - 1e-12)

    def next_breakpoint(self, t: float) -> float | None:
        return next((b for b in self.breakpoints if b > t * (1.0 + 1e-12) + 1e-14), None)

    def propose(self, t: float) -> float:
        """The next step size from t: dt, clipped to t_end and to the next breakpoint."""
        h = min(self.dt, self.t_end - t)
        nxt = self.next_breakpoint(t)
        if nxt is not None and t + h > nxt * (1.0 + 1e-12):
            h = nxt - t
        return h

    def start(self, t: float, state: StateFunction) -> None:
        """The run starts at t from the state ``state()`` (used by controllers that keep a history)."""

    def check(self, t: float, h: float, state: StateFunction) -> bool:
        """Whether a converged step of size h from t is accepted (always, at a fixed step)."""
        return True

    def at_breakpoint(self, t: float) -> bool:
        """Whether t is one of the breakpoints (where the loading rate jumps: multistep history across it
        is wrong, so a step from there starts afresh)."""
        return any(abs(t - b) <= 1e-12 * max(1.0, abs(b)) for b in self.breakpoints)

    def reject(self, t: float, h: float, why: str) -> float:
        """A failed solve: the smaller step to retry with, or StepFailure after max_cutbacks."""
        if self.cuts >= self.max_cutbacks:
            raise StepFailure(f"{why} at t = {t:.6g} with dt = {h:.3g} after {self.cuts} cut-backs")
        self.cuts += 1
        self.total_cutbacks += 1
        self.dt = h / 2.0
        return self.dt

    #: Attributes that change during a run (what a checkpoint must keep); the rest comes from the scene.
    state_keys: tuple[str, ...] = ("dt", "cuts", "total_cutbacks")

    def state(self) -> dict[str, float | int]:
        return {k: getattr(self, k) for k in self.state_keys}

    def restore(self, state: dict[str, float | int]) -> None:
        for k in self.state_keys:
            setattr(self, k, state[k])

    def accept(self, t: float, h: float) -> None:
        """A step of size h from t was accepted."""
        self.cuts = 0
        if self.dt < self.dt_target:
            self.dt = min(self.dt_target, 2.0 * h)


@dataclass
class Step:
    """An accepted step: its size, the solve that made it and what it took to get there."""

    h: float
    alpha: float  # the scheme's evaluation weight: t_eval = t + alpha h
    result: StepResult
    iterations: int  # Newton iterations of every attempt of this step
    cutbacks: int  # failed Newton solves of this step
    rejections: int  # solved attempts the error estimate rejected
    error: float | None  # the accepted error estimate / tolerance (adaptive control)


class Stepper(Protocol):
    """What :func:`take_step` drives: a scene run (:class:`epimech.run.loop.SceneRun`) or a bare
    :class:`epimech.discretisation.problem.StepProblem`."""

    @property
    def scheme(self) -> str: ...

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult: ...
    def rollback(self) -> None: ...
    def step_state(self) -> Sequence[np.ndarray]: ...


def end_state_failure(run: Stepper) -> str | None:
    """Why the converged step's end state is not admissible (``run.check_step()``: M not SPD, NaN in
    M, an inverted cell), or None; a bare step problem has no such checks."""
    check: Callable[[], str | None] | None = getattr(run, "check_step", None)
    return check() if check is not None else None


def take_step(
    run: Stepper,
    control: FixedStepControl,
    t: float,
    dt_prev: float | None,
    before_solve: Callable[[float], None] = lambda t_eval: None,
) -> Step:
    """Solve the step from t: propose dt, solve, let the controller judge; retry until accepted.

    ``dt_prev`` is the previous step (None at the start and after a breakpoint: BDF2 then takes a
    backward-Euler step). ``before_solve(t_eval)`` runs before each attempt (the loading's
    time-dependent constants). A converged step is judged first by the run's end-of-step checks
    (:func:`end_state_failure`; a failure is a cut-back like a failed solve), then by the controller.
    The run is left with the accepted step's solution, not yet advanced (call its ``accept()`` after
    the step's diagnostics). Raises :class:`StepFailure`.
    """
    label = getattr(run, "newton_label", "Newton (SNES)")
    h = control.propose(t)
    its = cuts = rejections = 0
    while True:
        alpha = weights(run.scheme, h, dt_prev).alpha
        before_solve(t + alpha * h)
        res = run.attempt(t, h, dt_prev)
        its += res.iterations
        why = None if not res.converged else end_state_failure(run)
        if res.converged and why is None:
            if control.check(t, h, run.step_state):
                break
            rejections += 1
            run.rollback()
            h_new = control.propose(t)
            log.info(
                "t = %.6g: step dt = %.3g rejected (error estimate %.3g x tolerance); retrying with dt = %.3g",
                t,
                h,
                control.last_error or float("nan"),
                h_new,
            )
            h = h_new
            continue
        run.rollback()
        if why is None:
            detail = getattr(res, "detail", "") or f"reason {res.reason}"
            why = f"{label} did not converge ({detail}; {res.iterations} iterations)"
        h_new = control.reject(t, h, why)
        cuts += 1
        log.warning("t = %.6g: %s with dt = %.3g; retrying with dt = %.3g", t, why, h, h_new)
        h = h_new
    control.accept(t, h)
    return Step(h, alpha, res, its, cuts, rejections, control.last_error)
