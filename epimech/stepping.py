"""Time-step control: which dt to try next, and what to do when a step fails.

The fixed-step controller uses the scene's dt, clipped so that t_end and the loading's
breakpoints (e.g. the end of a stretch, where the loading rate jumps) are hit exactly. A step
whose Newton solve fails is retried with dt/2, at most ``max_cutbacks`` times in a row; after a
cut-back, dt grows back by 2x per accepted step.
"""

from __future__ import annotations

from collections.abc import Sequence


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

    def done(self, t: float) -> bool:
        return t >= self.t_end * (1.0 - 1e-12)

    def propose(self, t: float) -> float:
        """The next step size from t: dt, clipped to t_end and to the next breakpoint."""
        h = min(self.dt, self.t_end - t)
        nxt = next((b for b in self.breakpoints if b > t * (1.0 + 1e-12) + 1e-14), None)
        if nxt is not None and t + h > nxt * (1.0 + 1e-12):
            h = nxt - t
        return h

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
    state_keys = ("dt", "cuts", "total_cutbacks")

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
