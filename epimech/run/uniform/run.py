"""A single uniform-field run (``solver.kind = "uniform"``): a batch of one point.

Its steps are those of :class:`epimech.run.uniform.batch.UniformBatch` (the one uniform stepper, the
same as a sweep's or a fit's points); :class:`UniformRun` is run like every solver
(:func:`epimech.run.stepping.loop.run_solver`: run.json, series.h5, the log, checkpoints, restart,
SIGTERM, observers). The batch runs in chunks up to the next checkpoint interval (every step with
observers), and the series rows of a chunk are evaluated in one block.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import MeshLoading, build_loading
from epimech.discretisation.solvers.failures import StepResult
from epimech.discretisation.uniform_step import UniformProblem, to_tensor
from epimech.run.output.checkpoint import LoopState, read_arrays, write_arrays
from epimech.run.output.record import SolverRecord
from epimech.run.stepping.base import SolverBase
from epimech.run.stepping.control import StepControl
from epimech.run.stepping.loop import SimulationError, TimeLoop
from epimech.run.stepping.solver import Observer
from epimech.run.uniform.batch import (
    FAILED,
    OUTCOME_REASONS,
    RUNNING,
    PointHistory,
    Reasons,
    UniformBatch,
    uniform_key,
)
from epimech.run.uniform.rows import history_rows, series_rows
from epimech.scene import Scene

import dolfinx
from mpi4py import MPI

log = logging.getLogger(__name__)
ONE = np.zeros(1, dtype=int)


def one_point_batch(scene: Scene, problems: dict[tuple, UniformProblem], *, record: bool) -> UniformBatch:
    """The batch of one point of a scene that must run as a uniform field (a named error if it cannot)."""
    if scene.initial.M != "isotropic":
        raise SimulationError(
            f"solver.kind = 'uniform' starts from M = M0 I; initial.M = {scene.initial.M!r} needs solver.kind = 'fem'"
        )
    if uniform_key(scene) is None:
        UniformProblem.structure(scene)  # names a coefficient that is not a number
        raise SimulationError(
            f"solver.kind = 'uniform' needs a loading with a uniform solution; loading.type = "
            f"{scene.loading.type!r} has none (known: stretch, contraction_elongation, shear)"
        )
    return UniformBatch([scene], problems, record=record)


class UniformRun(SolverBase):
    """A scene solved as a uniform field: the loop, checks and output contract of every run."""

    series_buffered = True
    newton_label = UniformBatch.newton_label

    def __init__(
        self, scene: Scene, comm: MPI.Comm = MPI.COMM_SELF, problems: dict[tuple, UniformProblem] | None = None
    ) -> None:
        """``problems``: compiled problems to reuse, by :meth:`UniformProblem.structure` (a sweep passes
        one dict to all its points; new structures are added to it)."""
        t0 = time.perf_counter()
        self.scene, self.comm = scene, comm
        self.problems = problems if problems is not None else {}
        # the loading's constants (for run.json's record) on a one-cell mesh
        self.loading: MeshLoading = build_loading(
            dolfinx.mesh.create_unit_square(MPI.COMM_SELF, 1, 1), loading=scene.loading
        )
        self.batch = one_point_batch(scene, self.problems, record=True)
        self.scheme = self.batch.scheme
        self.setup_time = time.perf_counter() - t0

    def set_initial(self) -> None:
        self.batch = UniformBatch([self.scene], self.problems, record=True)

    def make_control(self) -> StepControl:
        return self.batch.control

    checkpoint_names = ("m_n", "m_nm1", "u", "area")  # the state a restart continues from
    restartable = True

    def save_state(self, out: Path, state: LoopState) -> None:
        """A checkpoint: the point's arrays and the loop's ``state`` (:mod:`epimech.run.output.checkpoint`)."""
        s = self.scene
        arrays = self.batch.checkpoint_arrays(0)
        write_arrays(out, self.comm, arrays, state, solver=s.solver.kind, scene=s.to_dict(), scene_file=s.path)
        log.info("checkpoint at t = %.6g (step %d)", state.t, state.step)

    def load_state(self, out: Path) -> LoopState:
        """The checkpoint's loop state; the point continues from its state there."""
        arrays, st = read_arrays(out, self.comm, self.checkpoint_names, solver=self.scene.solver.kind)
        self.set_initial()
        self.batch.restore(0, t=st.t, steps=st.step, dt_prev=st.dt_prev, arrays=arrays)
        return st

    def state(self) -> list[np.ndarray]:
        return [self.batch.m_n[0]]

    def row(self, t: float, dt: float, t_eval: float, its: int, cutbacks: int, solved: bool) -> dict[str, Any]:
        """The series row of the point's current state (an observer's view of the run)."""
        b = self.batch
        meta = (t, dt, t_eval, its, cutbacks)
        if not solved:
            return history_rows(b, [(b.initial_inputs[0], (*meta, float(b.initial_area[0])))], PointHistory())[0]
        step = PointHistory([t], [dt], [t_eval], [its], [cutbacks], [float(b.area[0])], [b.last_inputs[0]])
        return history_rows(b, [], step)[0]

    def describe(self) -> str:
        return f"uniform field ({self.batch.problem.n} unknowns)"

    def integrate(self, loop: TimeLoop, observers: Sequence[Observer], first_outputs: bool) -> None:
        """The batch of one in chunks (to the next checkpoint interval; one step with observers): after
        each, its series rows, observers, a checkpoint when due and a stop on SIGTERM/SIGINT."""
        b = self.batch
        self._take_rows(loop, first=first_outputs)
        for obs in observers:
            obs(self, loop.t, loop.step)
        every = self.scene.output.checkpoint_interval or 100
        chunk = 1 if observers else every
        wall = time.perf_counter()
        while b.status[0] == RUNNING:
            iterations = int(b.iterations[0])
            b.run(until_step=(loop.step // chunk + 1) * chunk)
            steps = int(b.steps[0]) - loop.step
            loop.t, loop.step = float(b.t[0]), int(b.steps[0])
            loop.dt_prev = None if np.isnan(b.dt_prev[0]) else float(b.dt_prev[0])
            loop.newton_iterations += int(b.iterations[0]) - iterations
            self._take_rows(loop, first=False)
            if b.status[0] == FAILED:
                raise SimulationError(str(b.errors[0]))
            loop.step_times += [(time.perf_counter() - wall) / max(steps, 1)] * steps
            wall = time.perf_counter()
            for obs in observers:
                obs(self, loop.t, loop.step)
            if loop.bar:
                loop.bar.update(loop.t - loop.bar.n)
            if b.steady[0]:
                loop.reached_steady()
                break
            loop.checkpoint_if_due()
            loop.stop_if_requested()
        loop.checkpoint()  # a completed run can be extended (--set time.t_end=...)

    def _take_rows(self, loop: TimeLoop, *, first: bool) -> None:
        """The series rows of the steps taken since the last call (and t = 0's if ``first``)."""
        for row in series_rows(self.batch, 0, first=first):
            loop.write_row(row)

    def record(self) -> SolverRecord:
        return SolverRecord(
            dofs=self.batch.problem.n,
            cells=0,
            frame="uniform",
            active_coefficients=list(self.batch.problem.active),
            pressure_pinned=False,
            constraints={"uniform": _describe(self.loading)},
            petsc_options={},
        )


class UniformCompanion:
    """The uniform solution stepped beside a 2D run (its Eulerian inflow M): one point, the same step."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.problems: dict[tuple, UniformProblem] = {}
        self.batch = one_point_batch(scene, self.problems, record=False)
        self._h = 0.0

    def set_initial(self) -> None:
        self.batch = UniformBatch([self.scene], self.problems)

    @property
    def M_n(self) -> np.ndarray:
        return to_tensor(self.batch.m_n[0])

    @property
    def M1(self) -> np.ndarray:
        """M at the end of the step just attempted."""
        return to_tensor(self.batch.step_state(ONE)[0][0])

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult:
        b, h1 = self.batch, np.array([h])
        prev = np.array([np.nan if dt_prev is None else dt_prev])
        res = b.attempt(ONE, np.array([t]), h1, prev, b.scheme.weight_rows(h1, prev))
        self._h = h
        ok, its = bool(res.converged[0]), int(res.iterations[0])
        assert isinstance(res.detail, Reasons)
        reason = int(OUTCOME_REASONS[res.detail.outcome[0]])
        return StepResult(ok, its, reason, detail="" if ok else res.detail[0])

    def rollback(self) -> None:
        """Nothing to undo: every attempt starts from the accepted state."""

    def accept(self) -> None:
        self.batch.take_solved(ONE, np.array([self._h]))

    checkpoint_names = UniformRun.checkpoint_names

    def checkpoint_arrays(self) -> dict[str, np.ndarray]:
        return self.batch.checkpoint_arrays(0)

    def restore_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`checkpoint_arrays` (after :meth:`set_initial`)."""
        self.batch.restore_arrays(0, arrays)


def _describe(loading: MeshLoading) -> dict[str, list[str]]:
    hom = loading.uniform
    assert hom is not None

    def text(Cm: Any, val: Any, name: str) -> str:
        terms = [f"{c:g} {name}_{'xy'[i]}{'xy'[j]}" for i, row in enumerate(Cm) for j, c in enumerate(row) if c]
        return " + ".join(terms) + f" = {val}"

    return {
        "velocity": [text(C, v, "L") for C, v in hom.velocity],
        "stress": [text(C, v, "sigma") for C, v in hom.stress],
    }
