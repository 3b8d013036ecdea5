"""What a solver gives the run that drives it: the 2D run and the single uniform run.

:func:`epimech.run.stepping.loop.run_solver` runs any :class:`RunSolver` into a directory: the lock,
run.json, the log, series.h5, fields.xdmf, checkpoints, restart and signals are the loop's; the
solver holds the state and integrates it (:meth:`RunSolver.integrate`). A solver that takes one
implicit step at a time (:class:`StepSolver`, the 2D run) integrates with
:func:`epimech.run.stepping.loop.integrate_steps`; the uniform run integrates its batch of one.
:class:`epimech.run.stepping.base.SolverBase` gives the optional parts their defaults.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from epimech.discretisation.boundaries import MeshLoading
from epimech.discretisation.forms.schemes import Scheme
from epimech.run.output.checkpoint import LoopState
from epimech.run.output.record import SolverRecord
from epimech.run.stepping.control import StepControl
from epimech.scene.schema import Scene

from mpi4py import MPI

#: ``observer(solver, t, step)``: called at the start and after every accepted step.
Observer = Callable[[Any, float, int], None]


class RunSolver(Protocol):
    """A solver of a scene as the run drives it."""

    scene: Scene
    comm: MPI.Comm
    loading: MeshLoading
    scheme: Scheme
    setup_time: float
    series_buffered: bool  # rows kept in memory and written in blocks (the uniform run)
    closed: bool

    restartable: bool  # whether save_state writes checkpoints that load_state resumes from

    def load_inputs(self) -> None:
        """Read the input files the run needs (before the output directory is touched)."""
        ...

    def set_initial(self) -> None: ...
    def row(self, t: float, dt: float, t_eval: float, its: int, cutbacks: int, solved: bool) -> dict[str, Any]:
        """One series.h5 row; ``t_eval``: where the step's rates and stresses were evaluated."""
        ...

    def state(self) -> Sequence[np.ndarray]:
        """The time-integrated state at t_n, as arrays of nodal values (for the adaptive control)."""
        ...

    def make_control(self) -> StepControl:
        """The step controller of the run's point ([time], the loading's breakpoints)."""
        ...

    def record(self) -> SolverRecord:
        """What run.json says of the solver."""
        ...

    def integrate(self, loop: Any, observers: Sequence[Observer], first_outputs: bool) -> None:
        """Integrate from the state of ``loop`` (the run's :class:`epimech.run.stepping.loop.TimeLoop`)
        to the end, writing through it."""
        ...

    def open_fields(self, out: Path, start: int = 0) -> Any:
        """The field writer (None: no fields); ``start``: outputs already written (restart)."""
        ...

    def write_fields(self, writer: Any, t: float) -> None: ...
    def solver_metrics(self) -> dict[str, Any]:
        """run.json's ``solver_metrics`` (collective; empty: none)."""
        ...

    def describe(self) -> str: ...
    def log_warnings(self) -> None: ...
    def save_state(self, out: Path, state: LoopState) -> None: ...
    def load_state(self, out: Path) -> LoopState: ...
    def fresh_start(self) -> None:
        """Drop what a restart could not restore (e.g. a kept Jacobian)."""
        ...

    def close(self) -> None: ...


class StepSolver(RunSolver, Protocol):
    """A solver that takes one implicit step at a time (:func:`epimech.run.stepping.loop.integrate_steps`)."""

    newton_label: str

    def attempt(self, t: float, h: float, dt_prev: float | None) -> Any:
        """One implicit step from t (a :class:`epimech.discretisation.solvers.failures.StepResult`)."""
        ...

    def check_step(self) -> str | None:
        """Why the solved (not yet accepted) end state is inadmissible, or None."""
        ...

    def rollback(self) -> None: ...
    def accept(self) -> None: ...
    def step_change(self) -> float:
        """max |M(t+h) - M(t)| / (h max |M|) of the step just accepted."""
        ...

    def step_state(self) -> Sequence[np.ndarray]:
        """:meth:`state` of the step just solved."""
        ...
