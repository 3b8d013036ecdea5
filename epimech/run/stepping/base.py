"""The parts of a solver that most solvers share: their defaults and ``run()``
(:func:`epimech.run.stepping.loop.run_solver` of the solver itself).

A solver is a context manager: leaving ``with`` calls :meth:`SolverBase.close` (the collective
teardown of the solver, on every rank).
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any

from epimech.run.stepping.adaptive import make_control
from epimech.run.stepping.control import StepControl, run_breakpoints
from epimech.run.stepping.loop import run_solver
from epimech.run.stepping.solver import RunSolver


class SolverBase:
    """Defaults of :class:`epimech.run.stepping.solver.RunSolver`'s optional parts."""

    setup_time: float = 0.0
    series_buffered = False  # uniform runs keep rows in memory and write series.h5 in blocks
    newton_label = "Newton (SNES)"  # how failures name the nonlinear solver
    closed = False  # set by close(): the solver cannot be used any more

    #: ``solver.run(out, force, progress, quiet, observers, restart)``: :func:`epimech.run.stepping.loop.run_solver`
    #: of this solver.
    run = run_solver

    def load_inputs(self) -> None:
        """Read the input files the run needs (before the output directory is touched)."""

    def open_fields(self, out: Path, start: int = 0) -> Any:
        return None

    def write_fields(self, writer: Any, t: float) -> None:
        pass

    def solver_metrics(self) -> dict[str, Any]:
        return {}

    def describe(self) -> str:
        return ""

    def log_warnings(self) -> None:
        """Warnings about the scene, logged at the start of a run."""

    def fresh_start(self) -> None:
        """Drop what a restart could not restore (e.g. a kept Jacobian)."""

    def make_control(self: RunSolver) -> StepControl:
        tcfg = self.scene.time
        return make_control(self.scheme, [tcfg], [run_breakpoints(self.loading.breakpoints, tcfg)], self.comm)

    #: Whether the solver's checkpoints can be resumed from (its save_state / load_state).
    restartable = False

    def close(self) -> None:
        """Release the solver's resources (collective: call on every rank; idempotent)."""
        self.closed = True

    def __enter__(self) -> Any:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
