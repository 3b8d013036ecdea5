"""The homogeneous (uniform-field) path: a scene whose fields do not depend on position.

The step is :class:`epimech.run.uniform_problem.HomogeneousProblem` (the shape equation, Eq. 2,
with the loading's constraints on L and sigma; force balance, Eq. 17, holds identically). A run
writes the same run.json / series.h5 contract as a 2D run (:class:`HomogeneousRun`). Its time loop
is the shared one of :class:`epimech.run.loop.SceneRun`, or, when nothing needs it step by step
(no observers, no restart, fixed steps), a lean loop with the same controller and the same steps
on a one-row batch of the C Newton (:class:`epimech.run.batched.OnePoint`), whose rows are
evaluated after the loop: ~30 us a step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import MeshLoading as Loading
from epimech.discretisation.boundaries import build_loading
from epimech.discretisation.failures import (
    StepResult,
    reason_name,
)
from epimech.discretisation.schemes import SCHEMES, weights
from epimech.run.loop import LoopRun, Observer, SceneRun, SimulationError, state_row
from epimech.run.step_control import FixedStepControl, StepFailure, take_step
from epimech.run.uniform_problem import (  # noqa: F401  (the uniform path's public names)
    MAX_NEWTON,
    SCHEME_INPUTS,
    HomogeneousProblem,
    scene_numbers,
    shape_check,
    spd_failure,
    to_tensor,
)
from epimech.scene import Scene

import dolfinx
from mpi4py import MPI

if TYPE_CHECKING:
    from epimech.run.batched import OnePoint

log = logging.getLogger(__name__)


class HomogeneousRun(SceneRun):
    """A scene solved as a uniform field: same loop, checks and output contract as the 2D run."""

    series_buffered = True
    newton_label = "Newton (uniform field)"
    #: Integrate as a batch of one point (:class:`epimech.run.batched.UniformBatch`, the same steps)
    #: when nothing needs the step-by-step loop: no observers, no restart, no adaptive steps. It
    #: writes the final checkpoint only (save_state at the end; the whole run takes milliseconds).
    batched_loop = True

    def __init__(
        self, scene: Scene, comm: MPI.Comm = MPI.COMM_SELF, problems: dict[tuple, HomogeneousProblem] | None = None
    ) -> None:
        """``problems``: compiled problems to reuse, by :meth:`HomogeneousProblem.structure` (a sweep
        passes one dict to all its points; new structures are added to it)."""
        t0 = time.perf_counter()
        self.scene = scene
        self.comm = comm
        self.scheme = scene.time.scheme
        if scene.initial.M != "isotropic":
            raise SimulationError(
                f"solver.kind = 'homogeneous' starts from M = M0 I; initial.M = "
                f"{scene.initial.M!r} needs solver.kind = 'fem'"
            )
        if self.scheme not in SCHEMES:
            raise SimulationError(f"time.scheme = {self.scheme!r} is not known")
        # the loading's constants live on a one-cell mesh; their numbers are read each step
        self._mesh = dolfinx.mesh.create_unit_square(MPI.COMM_SELF, 1, 1)
        self.loading = build_loading(self._mesh, loading=scene.loading)
        key = HomogeneousProblem.structure(scene) if self.loading.homogeneous is not None else None
        if problems is not None and key is not None and key in problems:
            self.problem = problems[key]
            self.problem.configure(model=scene.model, signal=scene.signal)
        else:  # raises if the loading has no uniform solution (key None)
            self.problem = HomogeneousProblem(
                model=scene.model, signal=scene.signal, loading=self.loading, kind=scene.loading.type
            )
            if problems is not None and key is not None:
                problems[key] = self.problem
        self.rtol = scene.solver.newton_rtol
        self.setup_time = time.perf_counter() - t0

    # state: M_n, M_nm1 (3 components), the last step's unknowns u, the tissue area
    def set_initial(self) -> None:
        M0 = self.scene.model.M0
        self.m_n = np.array([M0, 0.0, M0])
        self.m_nm1 = self.m_n.copy()
        self.u = np.zeros(self.problem.n)
        self.u[:3] = self.m_n
        self.u_trial = self.u.copy()
        g = self.scene.geometry
        self.area = g.length * g.height
        self._h = 0.0
        self._step: dict[str, Any] | None = None

    @property
    def M_n(self) -> np.ndarray:
        return to_tensor(self.m_n)

    @property
    def M1(self) -> np.ndarray:
        """M at the end of the step just attempted."""
        return to_tensor(self.u_trial[:3])

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult:
        w = weights(self.scheme, h, dt_prev)
        t_eval = t + w.alpha * h
        self.loading.update(t_eval)
        self.problem.set_step(w, h, t_eval, self.m_n, self.m_nm1, self.loading.values())
        u0 = self.u.copy()
        u0[:3] = self.m_n
        u, ok, its, reason = self.problem.newton(u0, self.rtol)
        self.u_trial = u
        self._h = h
        return StepResult(ok, its, int(reason), detail="" if ok else reason_name(reason))

    def rollback(self) -> None:
        self.u_trial = self.u.copy()

    def accept(self) -> None:
        u = self.u_trial
        d = self.problem.diagnostics(u)
        L = to_tensor_full(u[3:7])
        self._step = {
            "grad_v": L,
            "sigma": d["sigma"],
            "Dr": d["Dr"],
            "entropy_production": float(d["entropy_production"]),
        }
        self.area *= float(np.exp(self._h * np.trace(L)))
        self.m_nm1, self.m_n = self.m_n, u[:3].copy()
        self.u = u.copy()

    def step_change(self) -> float:
        return float(np.max(np.abs(self.m_n - self.m_nm1)) / (self._h * np.max(np.abs(self.m_n))))

    checkpoint_names = ("m_n", "m_nm1", "u", "area")  # the state a restart continues from

    def checkpoint_arrays(self) -> dict[str, np.ndarray]:
        return {"m_n": self.m_n, "m_nm1": self.m_nm1, "u": self.u, "area": np.array(self.area)}

    def restore_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.m_n, self.m_nm1, self.u = arrays["m_n"], arrays["m_nm1"], arrays["u"]
        self.u_trial, self.area = self.u.copy(), float(arrays["area"])

    def state(self) -> list[np.ndarray]:
        return [self.m_n]

    def step_state(self) -> list[np.ndarray]:
        return [self.u_trial[:3]]

    def check_step(self) -> str | None:
        return spd_failure(self.u_trial[:3])

    def row(self, t: float, dt: float, t_eval: float, its: int, cutbacks: int, solved: bool) -> dict[str, Any]:
        u = self.u.copy()
        u[:3] = self.m_n
        d = self.problem.diagnostics(u)
        return state_row(
            t,
            dt,
            t_eval,
            its,
            cutbacks,
            c=float(d["c"]),
            elongation=d["elongation"],
            M=to_tensor(self.m_n),
            step=self._step if solved else None,
            area=self.area,
            shape=shape_check(self.m_n),
        )

    def describe(self) -> str:
        return f"uniform field ({self.problem.n} unknowns)"

    def _integrate(self, loop: LoopRun, observers: Sequence[Observer], first_outputs: bool) -> None:
        """The lean loop where it can be (:attr:`batched_loop`), else the generic loop; both take the
        same steps with the same controller and write the same rows."""
        if not (self.batched_loop and first_outputs and not observers and type(loop.control) is FixedStepControl):
            loop.info["time_loop"] = "generic"
            return super()._integrate(loop, observers, first_outputs)
        from epimech.run.batched import OnePoint

        loop.info["time_loop"] = "batched"
        one = OnePoint(self.scene, {HomogeneousProblem.structure(self.scene): self.problem})
        try:
            self._lean_steps(loop, one)
        finally:
            self._take_lean(loop, one)
        if loop.bar:
            loop.bar.update(loop.t)
        self._checkpoint(loop)  # as the generic loop: a completed run can be extended

    def _take_lean(self, loop: LoopRun, one: OnePoint) -> None:
        """The lean loop's state and its series rows since the last call, into the run."""
        if loop.series:
            for row in one.take_rows():
                loop.guard.write("series.h5", loop.series.append, row)
        self.m_n, self.m_nm1, self.u, self.area = one.m_n, one.m_nm1, one.u, one.area
        self.u_trial = self.u.copy()

    def _lean_outputs(self, loop: LoopRun, one: OnePoint) -> None:
        """Every output.checkpoint_interval steps (100 if 0), as the generic loop: a checkpoint when
        due (:meth:`_checkpoint_if_due`; the rows so far first), then a stop on SIGTERM/SIGINT (with
        the rows and a checkpoint). Rows are evaluated in one block per checkpoint, not per step."""
        every = self.scene.output.checkpoint_interval
        if loop.step % (every or 100):
            return
        take = partial(self._take_lean, loop, one)
        self._checkpoint_if_due(loop, write=take)
        if not every and loop.series and loop.series.due():  # no checkpoints: the rows, once a second
            take()
        self._stop_if_requested(loop, write=take)

    def _lean_steps(self, loop: LoopRun, one: OnePoint) -> None:
        """The generic loop's steps (:meth:`SceneRun._advance`, the check, the steady test) on
        :class:`OnePoint`, with the rows evaluated in blocks (at the checkpoints and the end)."""
        control, tol = loop.control, self.scene.time.steady_tol
        wall = time.perf_counter()
        while not control.done(loop.t):
            try:
                stp = take_step(one, control, loop.t, loop.dt_prev)
            except StepFailure as e:
                raise SimulationError(str(e)) from None
            loop.newton_iterations += stp.iterations
            h = stp.h
            change = one.accept(loop.t, h, loop.t + stp.alpha * h, stp.result.iterations, stp.cutbacks)
            loop.t += h
            loop.step += 1
            self._h = h
            loop.dt_prev = None if control.at_breakpoint(loop.t) else h
            if tol > 0 and all(b <= loop.t for b in control.breakpoints) and change < tol:
                loop.steady = True
                log.info("steady state at t = %.6g (step change < %g)", loop.t, tol)
                break
            self._lean_outputs(loop, one)
        steps = max(loop.step, 1)
        loop.step_times = [(time.perf_counter() - wall) / steps] * loop.step

    def info(self) -> dict[str, Any]:
        return {
            **self.base_info(),
            "dofs": self.problem.n,
            "cells": 0,
            "frame": "uniform",
            "active_coefficients": self.problem.active,
            "pressure_pinned": False,
            "constraints": {"homogeneous": _describe(self.loading)},
            "petsc_options": {},
        }


def to_tensor_full(l4: np.ndarray) -> np.ndarray:
    return np.array([[l4[0], l4[1]], [l4[2], l4[3]]])


def _describe(loading: Loading) -> dict[str, list[str]]:
    hom = loading.homogeneous
    assert hom is not None

    def text(Cm: Any, val: Any, name: str) -> str:
        terms = [f"{c:g} {name}_{'xy'[i]}{'xy'[j]}" for i, row in enumerate(Cm) for j, c in enumerate(row) if c]
        return " + ".join(terms) + f" = {val}"

    return {
        "velocity": [text(C, v, "L") for C, v in hom.velocity],
        "stress": [text(C, v, "sigma") for C, v in hom.stress],
    }
