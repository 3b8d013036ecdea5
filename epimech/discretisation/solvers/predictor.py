"""Newton's starting point for a step: the extrapolation of the last accepted states.

Without it Newton starts the step [t_n, t_n + dt] from the last state w_n. With
``solver.predictor = true`` (the default) it starts from the polynomial through the last accepted
states, evaluated at t_n + dt: with ``solver.predictor_order = 2`` (the default) the quadratic
through w_(n-2), w_(n-1), w_n once three are known,

    w_q = l_n w_n + l_(n-1) w_(n-1) + l_(n-2) w_(n-2)   (Lagrange weights of the step sizes),

and otherwise (order 1, or the first step after a break in the history) the line
w_l = w_n + (dt / dt_n) (w_n - w_(n-1)) (all of v, p and M; dt_n the last accepted step). Its
residual is O(dt^3) (O(dt^2) for the line) where w_n's is O(dt), as long as the history resolves
the motion. The quadratic is trusted only where its correction is small against the line's step,
||w_q - w_l|| <= QUADRATIC_TRUST ||w_l - w_n|| (max norms over all ranks): their ratio is about dt
over the time scale on which the states curve (dt / tau for a relaxation exp(-t / tau)); where it is
larger the line is taken, so that a start from an unresolved history does not lead Newton towards
another root of the step's equations (docs/performance.md). An extrapolated M that is not SPD is
not used. The Newton tolerance stays relative to the residual at w_n, the one Newton starts from
without a predictor (one residual evaluation more per step): the converged state meets the same
tolerance as without a predictor, and Newton takes at least one iteration from a prediction, so a
start that already meets the tolerance is still corrected.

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

from mpi4py import MPI

QUADRATIC_TRUST = 0.25
"""The quadratic start is taken only where its correction to the line is at most this fraction of
the line's own increment: ||w_q - w_l|| <= QUADRATIC_TRUST ||w_l - w_n||."""


def max_abs(a: np.ndarray, comm: MPI.Comm = MPI.COMM_SELF) -> float:
    """max |a| over the local arrays of the ranks of ``comm`` (collective): the trust test's norm."""
    return float(comm.allreduce(float(np.max(np.abs(a))) if a.size else 0.0, op=MPI.MAX))


class Predictor:
    """The starting states and sizes of the last two accepted steps; the extrapolated start of the next.

    The first step after the initial state or a restart primes it: its starting state is not the
    end of a step (the initial v = 0 is no velocity of the scene), so it is not extrapolated from."""

    def __init__(
        self,
        enabled: bool = True,
        order: int = 1,
        comm: MPI.Comm = MPI.COMM_SELF,
        trust: float = QUADRATIC_TRUST,
    ) -> None:
        self.enabled, self.order, self.comm, self.trust = enabled, order, comm, trust
        self.quadratic_not_trusted = 0  # quadratic starts not trusted (the line taken instead)
        self.line_not_trusted = 0  # steps started from w_n because the line's increment was not small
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
        line = w_n + (dt / h1) * (w_n - w1)
        if max_abs(line - w_n, self.comm) > self.trust * max_abs(w_n, self.comm):
            self.line_not_trusted += 1  # the state changes by O(1) in a step: no extrapolation resolves it
            return None
        if not older:
            return line
        w2, h2 = older[0]
        l1 = -dt * (dt + h1 + h2) / (h1 * h2)
        l2 = dt * (dt + h1) / (h2 * (h1 + h2))
        quadratic = (1.0 - l1 - l2) * w_n + l1 * w1 + l2 * w2  # the weights sum to 1
        if max_abs(quadratic - line, self.comm) > self.trust * max_abs(line - w_n, self.comm):
            self.quadratic_not_trusted += 1  # the states curve on the scale of dt: the history does not resolve them
            return line
        return quadratic
