"""Where a run's Newton solves spend their time and memory: the solver metrics of run.json.

A :class:`SolverMetrics` is owned by one :class:`~epimech.discretisation.solvers.step_solver.StepSolver`;
the solver wraps its callbacks with :meth:`SolverMetrics.wrap` so that every call is timed under
one of four names:

- ``residual``: assembling F (with the Dirichlet fixed point on the boundary),
- ``jacobian``: assembling J (and, with the iterative solver, the preconditioning matrix P),
- ``setup``: the factorisation (MUMPS) or the preconditioner set-up (AMG hierarchy, Schur blocks),
- ``solve``: the Krylov solves or back-substitutions (KSPSolve without its set-up; timed by the KSP's
  pre- and post-solve hooks, so not with ``snes_ksp_ew``, whose forcing term uses them: None then).

It also counts Newton and linear iterations (of this process: after a restart, from the restart
on). :meth:`SolverMetrics.summary` reduces over the ranks (times: max over ranks; peak resident
memory: max over ranks, from ``getrusage``).
"""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Callable
from typing import Any, TypeVar

from mpi4py import MPI

PHASES: tuple[str, ...] = ("residual", "jacobian", "setup", "solve")

F = TypeVar("F", bound=Callable[..., Any])


def peak_rss_mb() -> float:
    """This process's peak resident set size in MB (ru_maxrss: kB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


class SolverMetrics:
    """Times per phase (seconds, this rank) and iteration counts of a step solver."""

    def __init__(self) -> None:
        self.times: dict[str, float] = dict.fromkeys(PHASES, 0.0)
        self.calls: dict[str, int] = dict.fromkeys(PHASES, 0)
        self.newton_iterations = 0
        self.linear_iterations = 0
        self.nonlinear_solves = 0
        self._solve_started: float | None = None
        self.solves_timed = True

    def add(self, phase: str, seconds: float) -> None:
        self.times[phase] += seconds
        self.calls[phase] += 1

    def wrap(self, phase: str, fn: F) -> F:
        """``fn`` with each call timed under ``phase``."""

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.add(phase, time.perf_counter() - t0)

        return timed  # type: ignore[return-value]

    # KSP pre-/post-solve hooks (KSPSetPreSolve runs after the KSP's set-up, so this is the solve alone)
    def solve_started(self, *args: Any) -> None:
        self._solve_started = time.perf_counter()

    def solve_ended(self, *args: Any) -> None:
        if self._solve_started is not None:
            self.add("solve", time.perf_counter() - self._solve_started)
            self._solve_started = None

    def record(self, newton: int, linear: int) -> None:
        """One nonlinear solve took ``newton`` Newton and ``linear`` linear iterations in total."""
        self.nonlinear_solves += 1
        self.newton_iterations += newton
        self.linear_iterations += linear

    def summary(self, comm: MPI.Comm) -> dict[str, Any]:
        """The run.json entries (collective): counts, times (max over ranks) and peak RSS (max over ranks)."""
        times = {p: comm.allreduce(t, op=MPI.MAX) for p, t in self.times.items()}
        newton = self.newton_iterations
        return {
            "linear_iterations": self.linear_iterations,
            "linear_iterations_per_newton": self.linear_iterations / newton if newton else None,
            "peak_rss_mb": comm.allreduce(peak_rss_mb(), op=MPI.MAX),
            "time_residual": times["residual"],
            "time_jacobian": times["jacobian"],
            "time_setup": times["setup"],
            "time_solve": times["solve"] if self.solves_timed else None,
            "calls": dict(self.calls),
        }


def describe(summary: dict[str, Any]) -> str:
    """One log line of :meth:`SolverMetrics.summary`."""
    per = summary.get("linear_iterations_per_newton")
    solve = summary["time_solve"]
    return (
        f"{summary['linear_iterations']} linear iterations ({per:.3g} per Newton iteration), "
        if per is not None
        else "no Newton iteration, "
    ) + (
        f"peak RSS {summary['peak_rss_mb']:.0f} MB (max over ranks); time in residual "
        f"{summary['time_residual']:.3g} s, Jacobian {summary['time_jacobian']:.3g} s, "
        f"factorisation/PC set-up {summary['time_setup']:.3g} s, "
        + (f"solves {solve:.3g} s" if solve is not None else "solves not timed (snes_ksp_ew)")
    )
