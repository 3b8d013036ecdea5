"""Newton's starting point for a step: the extrapolation of the last accepted states.

Without it Newton starts the step [t_n, t_n + dt] from the last state w_n. With
``solver.predictor = true`` (the default) it starts from the polynomial through the last accepted
states, evaluated at t_n + dt: with ``solver.predictor_order = 2`` (opt-in) the quadratic
through w_(n-2), w_(n-1), w_n once three are known,

    w_p = l_n w_n + l_(n-1) w_(n-1) + l_(n-2) w_(n-2)   (Lagrange weights of the step sizes),

and otherwise (the default, order 1) the line w_n + (dt / dt_n) (w_n - w_(n-1)) (all of v, p and M; dt_n the last
accepted step). Its residual is O(dt^3) (O(dt^2) for the line) where w_n's is O(dt); an
extrapolated M that is not SPD is not used. The Newton tolerance stays relative to the residual at
w_n, the one Newton starts from without a predictor (one residual evaluation more per step): the
converged state meets the same tolerance, in fewer iterations (measured in docs/performance.md),
and Newton takes at least one iteration from a prediction (one that already met the tolerance was
once taken as it was, with the wrong M of an overshooting extrapolation).

The history is dropped wherever a restart could not restore it (the initial state, a restart, the
fresh start at every checkpoint interval), after a rejected or failed step, and at a breakpoint
(the stretch's stop is a kink of the motion: an extrapolation across it aims at the wrong branch). A Newton solve that
fails from w_p is repeated from w_n with the same dt, so the predictor never causes a cut-back. A
restart from a checkpoint written between two intervals (a stop on SIGTERM) starts without a
history: it agrees with the uninterrupted run to the Newton tolerance; ``solver.predictor = false``
(with ``solver.reuse_jacobian = false``) makes restarts repeat it to round-off.
"""

from __future__ import annotations

import numpy as np


class Predictor:
    """The starting states and sizes of the last two accepted steps; the extrapolated start of the next.

    The first step after the initial state or a restart primes it: its starting state is not the
    end of a step (the initial v = 0 is no velocity of the scene), so it is not extrapolated from."""

    def __init__(self, enabled: bool = True, order: int = 1) -> None:
        self.enabled, self.order = enabled, order
        self.history: list[tuple[np.ndarray, float]] = []  # (w_(n-k), t_(n-k+1) - t_(n-k)), k = 1, 2
        self.primed = False  # the last accepted step started from the end of a step

    def forget(self) -> None:
        self.history, self.primed = [], False

    def record(self, w_start: np.ndarray, dt: float) -> None:
        """A step from ``w_start`` (w_(n-1)) of size ``dt`` was accepted."""
        if self.enabled and self.primed and dt > 0.0:
            self.history = [(w_start.copy(), dt), *self.history[: self.order - 1]]
        self.primed = True

    def guess(self, w_n: np.ndarray, dt: float) -> np.ndarray | None:
        """w_p for a step of size ``dt`` from ``w_n``, or None without a history."""
        if not self.history:
            return None
        (w1, h1), *older = self.history
        if not older:
            return w_n + (dt / h1) * (w_n - w1)
        w2, h2 = older[0]
        l1 = -dt * (dt + h1 + h2) / (h1 * h2)
        l2 = dt * (dt + h1) / (h2 * (h1 + h2))
        return (1.0 - l1 - l2) * w_n + l1 * w1 + l2 * w2  # the weights sum to 1
