"""The homogeneous (uniform-field) path: a scene whose fields do not depend on position.

For a uniform state the force balance (Eq. 17) holds identically, and what is left is the shape
equation (Eq. 2) with the loading's constraints on the velocity gradient L and the stress sigma
(:class:`epimech.scene.loadings.HomogeneousConstraints`). One implicit step, with the same time scheme
as the finite-element run (:mod:`epimech.discretisation.schemes`), solves for u = (M1, L, p):

    (a1 M1 + a0 M_n + am M_nm1) / dt - f(M_e, L) = 0      (3 components, f from Eq. 2)
    C_k : L = l_k(t_e),   C_k : sigma(L, M_e, p) = s_k(t_e)  (the loading's 4 constraints)
    tr L = 0                                              (incompressible model only)

The residual is built from the same :class:`epimech.physics.model.TissueModel` as the FE forms, compiled
once by :class:`epimech.physics.pointwise.PointwiseExpression`, and its Jacobian is ``ufl.diff`` of it:
no formula is written twice. Newton on these 7-8 unknowns costs ~30 us per iteration, so a run
to a steady state takes milliseconds; it writes the same run.json / series.h5 contract as a 2D
run (:class:`HomogeneousRun`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from functools import partial
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import MeshLoading as Loading
from epimech.discretisation.boundaries import build_loading
from epimech.discretisation.diagnostics import ShapeCheck
from epimech.discretisation.failures import (
    NEWTON_CONVERGED,
    NEWTON_MAX_IT,
    NEWTON_NAN,
    NEWTON_SINGULAR,
    StepResult,
    reason_name,
)
from epimech.discretisation.schemes import SCHEMES, Weights, evaluation_state, weights
from epimech.discretisation.shape_equation import shape_equation
from epimech.physics.model import TissueModel
from epimech.physics.parameters import PARAMETER_NAMES, is_active
from epimech.physics.pointwise import PointwiseExpression
from epimech.physics.tensors import components_from_symmetric, ddot, direction, signal_tensor, symmetric_from_components
from epimech.run.loop import LoopRun, Observer, SceneRun, SimulationError, elongation_tensor, state_row
from epimech.run.step_control import FixedStepControl, StepFailure, take_step
from epimech.scene import ModelConfig, Scene, SignalConfig
from epimech.scene.expressions import to_ufl
from epimech.scene.loadings import Loading as LoadingSpec

import dolfinx
import ufl
from mpi4py import MPI

if TYPE_CHECKING:
    from epimech.run.batched import OnePoint

log = logging.getLogger(__name__)

SCHEME_INPUTS = ("a1", "a0", "am", "alpha")
MAX_NEWTON = 30


class HomogeneousProblem:
    """The compiled residual, Jacobian and step diagnostics of one uniform step of a scene."""

    def __init__(self, *, model: ModelConfig, signal: SignalConfig, loading: Loading | LoadingSpec, kind: str) -> None:
        """``loading``: the scene's loading (of type ``kind``), on a mesh or as the scene layer's spec
        (only its uniform constraints and the names of its constants are used)."""
        hom = loading.homogeneous
        if hom is None:
            raise SimulationError(
                f"solver.kind = 'homogeneous' needs a loading with a uniform solution; "
                f"loading.type = {kind!r} has none (known: stretch, contraction_elongation, "
                "shear)"
            )
        self.incompressible = bool(model.incompressible)
        self.n = 8 if self.incompressible else 7
        self.loading_names = sorted(loading.constants)
        self.values, self.phi = scene_numbers(model, signal)
        inputs: dict[str, tuple[int, ...]] = {"u": (self.n,), "M_n": (3,), "M_nm1": (3,), "dt": (), "t": (), "phi": ()}
        inputs |= {k: () for k in SCHEME_INPUTS}
        inputs |= {f"model_{k}": () for k in PARAMETER_NAMES}
        inputs |= {f"loading_{k}": () for k in self.loading_names}
        info: dict[str, Any] = {}

        def build(C: Mapping[str, Any], part: str) -> dict[str, Any]:
            Q = signal_tensor(direction(C["phi"]))
            tissue = TissueModel.from_values(
                self.values,
                lambda name, v: C[f"model_{name}"],
                energy=model.energy,
                hexagon_factor=model.hexagon_factor,
                incompressible=self.incompressible,
                Q=Q,
            )
            info["active"] = tissue.info["active"]
            u = ufl.variable(C["u"])
            M1 = symmetric_from_components(ufl.as_vector([u[0], u[1], u[2]]))
            L = ufl.as_matrix([[u[3], u[4]], [u[5], u[6]]])
            p = u[7] if self.incompressible else None
            M_n, M_nm1 = symmetric_from_components(C["M_n"]), symmetric_from_components(C["M_nm1"])
            w = SimpleNamespace(**{k: C[k] for k in SCHEME_INPUTS})
            M_e = evaluation_state(w, M1, M_n)
            fl = tissue.fluxes(L, M_e)
            sigma = tissue.stress(L, M_e, p)
            shape = components_from_symmetric(shape_equation(w, M1, M_n, M_nm1, C["dt"], L, fl.Dr))
            ns = {"t": C["t"], **{k: C[f"loading_{k}"] for k in self.loading_names}}
            rows = [shape[i] for i in range(3)]
            rows += [ddot(ufl.as_matrix(Cm), L) - to_ufl(val, ns, "loading constraint") for Cm, val in hom.velocity]
            rows += [ddot(ufl.as_matrix(Cm), sigma) - to_ufl(val, ns, "loading constraint") for Cm, val in hom.stress]
            if self.incompressible:
                rows.append(ufl.tr(L))
            R = ufl.as_vector(rows)
            if part == "newton":  # one packed expression: [R, J row by row]
                J = ufl.diff(R, u)
                return {"RJ": ufl.as_vector(rows + [J[i, j] for i in range(self.n) for j in range(self.n)])}
            c, _, cT = elongation_tensor(M1)
            return {
                "sigma": sigma,
                "Dr": fl.Dr,
                "entropy_production": tissue.entropy_production(L, M_e),
                "c": c,
                "elongation": cT,
            }

        self.exprs = [PointwiseExpression(partial(build, part=part), inputs) for part in ("newton", "diag")]
        self.active = info["active"]
        self.configure(model=model, signal=signal)

    @staticmethod
    def structure(scene: Scene) -> tuple:
        """What the compiled expressions depend on (not the coefficient values, which are inputs):
        two scenes with the same structure share one compiled problem."""
        m = scene.model
        values, _ = scene_numbers(m, scene.signal)
        active = tuple(sorted(k for k, v in values.items() if is_active(k, v)))
        return (scene.loading.type, m.energy, m.hexagon_factor, m.incompressible, active)

    def configure(self, *, model: ModelConfig, signal: SignalConfig) -> None:
        """Set the coefficient values and the signal angle (a scene of the same structure)."""
        self.values, self.phi = scene_numbers(model, signal)
        self.set(phi=self.phi, **{f"model_{k}": (v if np.isfinite(v) else 0.0) for k, v in self.values.items()})

    def set(self, **values: Any) -> None:
        for e in self.exprs:
            e.set(**values)

    def set_step(
        self,
        w: Weights,
        dt: float,
        t_eval: float,
        M_n: np.ndarray,
        M_nm1: np.ndarray,
        loading_values: Mapping[str, float],
    ) -> None:
        """The step's inputs: scheme weights, dt, t_eval, M at t_n and t_{n-1} (3 components), loading."""
        self.set(
            M_n=M_n,
            M_nm1=M_nm1,
            dt=dt,
            t=t_eval,
            **{k: getattr(w, k) for k in SCHEME_INPUTS},
            **{f"loading_{k}": loading_values[k] for k in self.loading_names},
        )

    def newton(self, u: np.ndarray, rtol: float) -> tuple[np.ndarray, bool, int, int]:
        """Newton from ``u`` until the update is below ``rtol`` relative to u; returns (u, converged,
        iterations, reason), the reason as the SNES one of the same outcome."""
        for it in range(1, MAX_NEWTON + 1):
            RJ = self.exprs[0](u=u)["RJ"]
            R, J = RJ[: self.n], RJ[self.n :].reshape(self.n, self.n)
            if not np.all(np.isfinite(R)):
                return u, False, it, NEWTON_NAN
            try:
                du = np.linalg.solve(J, -R)
            except np.linalg.LinAlgError:
                return u, False, it, NEWTON_SINGULAR
            u = u + du
            if np.max(np.abs(du)) <= rtol * max(np.max(np.abs(u)), 1e-300):
                return u, bool(np.all(np.isfinite(u))), it, NEWTON_CONVERGED
        return u, False, MAX_NEWTON, NEWTON_MAX_IT

    def diagnostics(self, u: np.ndarray) -> dict[str, np.ndarray]:
        d = self.exprs[1](u=u)
        assert isinstance(d, dict)  # the "diag" part builds a mapping of named expressions
        return d


def scene_numbers(model: ModelConfig, signal: SignalConfig) -> tuple[dict[str, float], float]:
    """The [model] coefficients and signal.phi as numbers (a uniform run has no fields)."""
    values = model.coefficient_values()
    numbers = {k: float(v) for k, v in values.items() if isinstance(v, (int, float))}
    bad = [k for k in values if k not in numbers]
    if bad:
        raise SimulationError(
            f"solver.kind = 'homogeneous' needs numbers for the model coefficients; "
            f"model.{bad[0]} is {values[bad[0]]!r}"
        )
    if not isinstance(signal.phi, (int, float)):
        raise SimulationError("solver.kind = 'homogeneous' needs a number for signal.phi")
    return numbers, float(signal.phi)


def to_tensor(m: np.ndarray) -> np.ndarray:
    return np.array([[m[0], m[1]], [m[1], m[2]]])


def shape_check(m: np.ndarray) -> ShapeCheck:
    """Eigenvalues and determinant of one M (the uniform analogue of diagnostics.check_shape)."""
    finite = bool(np.all(np.isfinite(m)))
    lam = np.linalg.eigvalsh(to_tensor(m)).min() if finite else -np.inf
    det = m[0] * m[2] - m[1] ** 2
    return ShapeCheck(float(lam), np.zeros(2), float(det), float(det), finite)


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

    def state(self) -> list[np.ndarray]:
        return [self.m_n]

    def step_state(self) -> list[np.ndarray]:
        return [self.u_trial[:3]]

    def check(self, t: float) -> None:
        chk = shape_check(self.m_n)
        if not chk.finite or chk.min_eigenvalue <= 0.0:
            raise SimulationError(
                f"M lost positive-definiteness at t = {t:.6g} (smallest eigenvalue {chk.min_eigenvalue:.3e})"
            )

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
            if loop.series:
                for row in one.rows_so_far():
                    loop.series.append(row)
            self.m_n, self.m_nm1, self.u, self.area = one.m_n, one.m_nm1, one.u, one.area
            self.u_trial = self.u.copy()
        if loop.bar:
            loop.bar.update(loop.t)
        self.save_state(loop.out, loop.state())  # as the generic loop: a completed run can be extended

    def _lean_steps(self, loop: LoopRun, one: OnePoint) -> None:
        """The generic loop's steps (:meth:`SceneRun._advance`, the check, the steady test) on
        :class:`OnePoint`, with the rows evaluated afterwards."""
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
            m = one.m_n
            lam = 0.5 * (m[0] + m[2]) - math.hypot(0.5 * (m[0] - m[2]), m[1])
            if not (math.isfinite(lam) and lam > 0.0):
                one.history.t.pop()  # the generic loop writes no row for a step that fails its check
                for k in ("dt", "t_eval", "iterations", "cutbacks", "area", "inputs"):
                    getattr(one.history, k).pop()
                self.m_n = one.m_n
                self.check(loop.t)
            loop.dt_prev = None if control.at_breakpoint(loop.t) else h
            if tol > 0 and all(b <= loop.t for b in control.breakpoints) and change < tol:
                loop.steady = True
                log.info("steady state at t = %.6g (step change < %g)", loop.t, tol)
                break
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
