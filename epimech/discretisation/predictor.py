"""Newton's starting point for a step: the linear extrapolation of the last two accepted states.

Without it Newton starts the step [t_n, t_n + dt] from the last state w_n. With
``solver.predictor = true`` (the default) it starts from

    w_p = w_n + (dt / dt_n) (w_n - w_(n-1))

(all of v, p and M; dt_n the last accepted step), a first-order predictor whose residual is
O(dt^2) where w_n's is O(dt) (an extrapolated M that is not SPD is not used). The Newton
tolerance stays relative to the residual at w_n, the one Newton starts from without a predictor
(one residual evaluation more per step): the converged state meets the same tolerance, in fewer
iterations (measured in docs/performance.md).

The history is dropped wherever a restart could not restore it (the initial state, a restart, the
fresh start at every checkpoint interval) and after a rejected or failed step. A Newton solve that
fails from w_p is repeated from w_n with the same dt, so the predictor never causes a cut-back. A
restart from a checkpoint written between two intervals (a stop on SIGTERM) starts without a
history: it agrees with the uninterrupted run to the Newton tolerance; ``solver.predictor = false``
(with ``solver.reuse_jacobian = false``) makes restarts repeat it to round-off.
"""

from __future__ import annotations

import numpy as np


class Predictor:
    """The last accepted step's starting state and step size; the extrapolated start of the next.

    The first step after the initial state or a restart primes it: its starting state is not the
    end of a step (the initial v = 0 is no velocity of the scene), so it is not extrapolated from."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.previous: np.ndarray | None = None  # w_(n-1)
        self.dt_previous = 0.0  # t_n - t_(n-1)
        self.primed = False  # the last accepted step started from the end of a step

    def forget(self) -> None:
        self.previous, self.primed = None, False

    def record(self, w_start: np.ndarray, dt: float) -> None:
        """A step from ``w_start`` (w_(n-1)) of size ``dt`` was accepted."""
        if self.enabled and self.primed:
            self.previous = w_start.copy()
            self.dt_previous = dt
        self.primed = True

    def guess(self, w_n: np.ndarray, dt: float) -> np.ndarray | None:
        """w_p for a step of size ``dt`` from ``w_n``, or None without a history."""
        if self.previous is None or self.dt_previous <= 0.0:
            return None
        return w_n + (dt / self.dt_previous) * (w_n - self.previous)
