"""Method of manufactured solutions (MMS) for the full (v, p, M) system.

An exact solution v(x, t) (divergence-free), p(x, t) and an SPD M(x, t) is chosen
(:class:`VortexSolution` for the spatial rates, :class:`AffineSolution`, which the FE spaces hold
exactly, for the time orders); the sources that make it solve the model exactly are derived symbolically
from the same UFL model the solver assembles (:class:`epimech.physics.model.TissueModel`):

    b = -div sigma(L, M, p),           L = d v / d x          (force balance, Eq. 17)
    S = dM/dt + (v . grad) M - f(M, L),  f = (L - D_r) M + M (L - D_r)^T    (Eq. 2)
    g = sigma(L, M, p) n               on the traction boundary (top)

The derivatives with respect to x and t are taken by ``ufl.diff`` with respect to UFL variables
standing for the evaluation position x_e and time t_e of the scheme, so the sources are exact at
the points where the step evaluates them (in the Lagrangian frame x_e depends on the unknown v,
and the Jacobian differentiates through it). The Dirichlet data on left, right and bottom are
v(x_e, t_e), through the same boundary path scenes use. :func:`run` integrates one case and
returns the L2 errors of v and p (on the last step's evaluation configuration, at t_e) and of M
(on the final mesh, at t_end). The M source is one of dM/dt: it needs model.formulation =
'direct' (the default). See docs/verification.md for the measured rates.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from epimech import _dolfinx  # bootstrap: before dolfinx, petsc4py, mpi4py
from epimech.discretisation.forms.sources import Sources
from epimech.discretisation.problem import StepProblem
from epimech.physics import kinematics
from epimech.physics.model import TissueModel
from epimech.physics.tensors import Expr, symmetric_from_components
from epimech.run.stepping.adaptive import make_control
from epimech.run.stepping.control import StepControl
from epimech.run.stepping.stepper import ONE, ScalarSystem, one_point, take_step
from epimech.scene.schema import SCHEMA, load_scene
from geometry import build_domain

import dolfinx
import ufl
from mpi4py import MPI

M0 = 1.0 / math.pi

#: Model of the MMS: every active coupling on, a non-trivial energy (2nd-order Euler perimeter).
MODEL: dict[str, Any] = {
    "energy": "euler2",
    "incompressible": True,
    "M0": M0,
    "gamma0": 0.2 * math.sqrt(M0),
    "kappa0": 0.4 / (2 * math.pi),
    "eta": 1.0,
    "nu1": 0.3,
    "eta1": 0.5,
    "zeta2": 0.5,
    "beta2": 0.3,
    "zetaQ": 0.4,
    "betaQ": 0.2,
    "dmu": 1.0,
}
SIGNAL_PHI = 0.4


class ExactSolution(Protocol):
    """v, p, M as UFL of a position vector x and a time t."""

    def velocity(self, x: Expr, t: Expr) -> Expr: ...
    def pressure(self, x: Expr, t: Expr) -> Expr: ...
    def shape(self, x: Expr, t: Expr) -> Expr: ...


def _shape_tensor(m: Expr, e1: Expr, e2: Expr) -> Expr:
    """M = M0 m [[1 + e1, e2], [e2, 1 - e1]]: SPD where m > 0 and e1^2 + e2^2 < 1."""
    return M0 * m * ufl.as_matrix([[1.0 + e1, e2], [e2, 1.0 - e1]])


@dataclass(frozen=True)
class VortexSolution:
    """A vortex on a uniform stretch: v = curl psi + lam (x, -y), with M and p varying in x and t.

    With lam != 0 the boundary moves (the Dirichlet data depend on x_e); ``tangential()`` is the
    variant with v.n = 0 on the unit square (no inflow, for a fixed Eulerian mesh).
    """

    lam: float = 0.2  # uniform stretch rate of the flow lam (x, -y)
    amp: float = 0.12  # vortex amplitude
    k: tuple[float, float] = (math.pi, 1.2 * math.pi)
    phase: tuple[float, float] = (0.3, 0.5)
    omega: float = 1.0  # time scale: every time dependence is through omega t

    @classmethod
    def tangential(cls, omega: float = 1.0) -> VortexSolution:
        return cls(lam=0.0, k=(math.pi, math.pi), phase=(0.0, 0.0), omega=omega)

    def stream(self, x: Expr, t: Expr) -> Expr:
        """psi = a(t) sin(k1 x + c1) sin(k2 y + c2), a(t) = amp (1 + sin(2 omega t) / 2)."""
        a = self.amp * (1.0 + 0.5 * ufl.sin(2.0 * self.omega * t))
        return a * ufl.sin(self.k[0] * x[0] + self.phase[0]) * ufl.sin(self.k[1] * x[1] + self.phase[1])

    def velocity(self, x: Expr, t: Expr) -> Expr:
        xv = ufl.variable(x)
        g = ufl.diff(self.stream(xv, t), xv)
        return ufl.as_vector([g[1] + self.lam * xv[0], -g[0] - self.lam * xv[1]])

    def pressure(self, x: Expr, t: Expr) -> Expr:
        return 0.3 * ufl.cos(self.omega * t) * ufl.sin(2.0 * x[0] + x[1]) + 0.1 * x[1]

    def shape(self, x: Expr, t: Expr) -> Expr:
        s = self.omega * t
        return _shape_tensor(
            1.0 + 0.2 * ufl.sin(x[0] + 2.0 * x[1]) * ufl.cos(s),
            0.3 * ufl.cos(1.5 * x[0] - x[1] + s),
            0.2 * ufl.sin(x[0] + x[1] + 0.5 * s),
        )


@dataclass(frozen=True)
class AffineSolution:
    """v = A(t) x (tr A = 0), p affine in x, M uniform: every field lies in the FE spaces on a mesh
    that moves affinely, so the error vs the exact solution is the time discretisation's (for the
    measured time orders). Only the flow that the time error of M induces through the traction
    boundary is not affine; the mesh resolves it (its errors on 2 x 2: docs/verification.md).
    """

    omega: float = 2.0

    def velocity(self, x: Expr, t: Expr) -> Expr:
        s = self.omega * t
        a, b, c = 0.3 * ufl.cos(s), 0.2 + 0.1 * ufl.sin(s), -0.15 * ufl.sin(2.0 * s)
        return ufl.as_vector([a * x[0] + b * x[1], c * x[0] - a * x[1]])

    def pressure(self, x: Expr, t: Expr) -> Expr:
        s = self.omega * t
        return 0.1 + 0.2 * ufl.sin(s) * x[0] - 0.1 * x[1]

    def shape(self, x: Expr, t: Expr) -> Expr:
        s = self.omega * t
        return _shape_tensor(1.0 + 0.2 * ufl.sin(s), 0.3 * ufl.sin(s + 0.4), 0.2 * ufl.cos(1.5 * s))


@dataclass(frozen=True)
class ExactFields:
    """The exact solution and what the model makes of it, at one (x, t) given as UFL variables."""

    x: Expr
    t: Expr
    v: Expr
    p: Expr
    M: Expr
    L: Expr
    sigma: Expr
    Dr: Expr


def exact_fields(model: TissueModel, exact: ExactSolution, x: Expr, t: Expr) -> ExactFields:
    xv, tv = ufl.variable(x), ufl.variable(t)
    v, p, M = exact.velocity(xv, tv), exact.pressure(xv, tv), exact.shape(xv, tv)
    L = ufl.diff(v, xv)
    fl = model.fluxes(L, M)
    return ExactFields(xv, tv, v, p, M, L, fl.stress(p if model.incompressible else None), fl.Dr)


def divergence(T: Expr, x: Expr) -> Expr:
    """(div T)_i = d T_ij / d x_j with respect to the UFL variable x."""
    i, j = ufl.indices(2)
    return ufl.as_vector(ufl.diff(T, x)[i, j, j], i)


def sources(model: TissueModel, exact: ExactSolution, traction_boundaries: tuple[str, ...] = ("top",)) -> Sources:
    """The body force, M source and tractions for which ``exact`` solves ``model``."""

    def force(x: Expr, t: Expr) -> Expr:
        e = exact_fields(model, exact, x, t)
        return -divergence(e.sigma, e.x)

    def shape(x: Expr, t: Expr) -> Expr:
        e = exact_fields(model, exact, x, t)
        material_rate = ufl.diff(e.M, e.t) + ufl.dot(ufl.diff(e.M, e.x), e.v)
        return material_rate - kinematics.shape_rate(e.M, e.L, e.Dr)

    def traction(x: Expr, t: Expr, n: Expr) -> Expr:
        return exact_fields(model, exact, x, t).sigma * n

    return Sources(force, shape, {name: traction for name in traction_boundaries})


def dirichlet_entries(
    exact: ExactSolution, names: tuple[str, ...] = ("left", "right", "bottom")
) -> list[dict[str, Any]]:
    """Velocity boundary entries whose data are the exact v at (x_e, t_e), component by component."""
    comps = [lambda x, t, j=j: exact.velocity(x, t)[j] for j in range(2)]
    return [{"name": n, "type": "velocity", "value": comps} for n in names]


def scene_table(
    nx: int,
    dt: float,
    t_end: float,
    scheme: str = "midpoint",
    M_degree: int = 1,
    frame: str = "lagrangian",
    linear: str = "mumps",
    adaptive: bool = False,
    tolerance: float = 1e-4,
    petsc_options: Mapping[str, Any] | None = None,
    reuse_jacobian: bool = True,
    v_degree: int = 2,
    M_family: str = "P",
) -> dict[str, Any]:
    """The raw scene of one MMS case (model :data:`MODEL`, unit square, nx x nx 'right' triangles)."""
    return {
        "scene": {"name": "mms"},
        "geometry": {"nx": nx, "ny": nx, "diagonal": "right"},
        "model": dict(MODEL),
        "signal": {"phi": SIGNAL_PHI},
        "time": {"t_end": t_end, "dt": dt, "scheme": scheme, "adaptive": adaptive, "tolerance": tolerance},
        "discretisation": {
            "frame": frame,
            "M_family": M_family,
            "M_degree": M_degree,
            "v_degree": v_degree,
            "quadrature_degree": 6,
        },
        "solver": {"linear": linear, "petsc_options": dict(petsc_options or {}), "reuse_jacobian": reuse_jacobian},
        "output": {"interval": 0, "series": False},
    }


def frame_available(frame: str) -> bool:
    """Whether this version of epimech has ``discretisation.frame = frame``."""
    return frame in (SCHEMA["discretisation"]["frame"].choices or ())


@dataclass
class Result:
    """Errors and costs of one MMS run."""

    errors: dict[str, float]
    dofs: int
    steps: int
    newton_iterations: int
    linear_iterations: int
    rejections: int
    wall_time: float  # time loop only
    setup_time: float  # forms, compilation, solver set-up
    info: dict[str, Any] = field(default_factory=dict)


class ErrorForms:
    """Squared L2 errors: v, p on the evaluation configuration at t_e; M on the current mesh at t."""

    def __init__(self, pb: StepProblem, exact: ExactSolution, degree: int = 8) -> None:
        mesh = pb.domain.mesh
        dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": degree})
        Je = pb.frame.volume_factor()
        x_e = pb.frame.position()
        self.t = dolfinx.fem.Constant(mesh, 0.0)
        ev = exact.velocity(x_e, pb.t_eval)
        forms = {"v": ufl.inner(pb.v - ev, pb.v - ev) * Je * dx}
        if pb.p is not None:
            forms["p"] = (pb.p - exact.pressure(x_e, pb.t_eval)) ** 2 * Je * dx
        eM = symmetric_from_components(pb.M_n) - exact.shape(ufl.SpatialCoordinate(mesh), self.t)
        self.solved = {k: dolfinx.fem.form(f) for k, f in forms.items()}
        self.final = {"M": dolfinx.fem.form(ufl.inner(eM, eM) * dx)}
        self.comm = mesh.comm

    def _eval(self, forms: Mapping[str, dolfinx.fem.Form]) -> dict[str, float]:
        return {
            k: math.sqrt(abs(self.comm.allreduce(dolfinx.fem.assemble_scalar(f), op=MPI.SUM))) for k, f in forms.items()
        }

    def of_solved_step(self) -> dict[str, float]:
        return self._eval(self.solved)

    def of_state(self, t: float) -> dict[str, float]:
        self.t.value = t
        return self._eval(self.final)


def _integrate(pb: StepProblem, control: StepControl, err: ErrorForms) -> tuple[float, dict[str, float], int, int, int]:
    """Step from t = 0 until ``control`` is done: (t, the errors of the last solved step, steps,
    Newton iterations, linear iterations)."""
    t, dt_prev, steps, its, lin = 0.0, None, 0, 0, 0
    e_solved: dict[str, float] = {}
    system = ScalarSystem(pb)
    done = lambda t: bool(control.done(ONE, np.array([t]))[0])  # noqa: E731
    while not done(t):
        st = take_step(system, control, t, dt_prev)
        its += st.total_iterations
        lin += system.last.linear_iterations
        if done(t + st.h):
            e_solved = err.of_solved_step()
        pb.accept()
        t += st.h
        dt_prev = st.dt_prev
        steps += 1
    return t, e_solved, steps, its, lin


def run(
    nx: int,
    dt: float,
    t_end: float,
    scheme: str = "midpoint",
    M_degree: int = 1,
    frame: str = "lagrangian",
    linear: str = "mumps",
    adaptive: bool = False,
    tolerance: float = 1e-4,
    exact: ExactSolution | None = None,
    petsc_options: Mapping[str, Any] | None = None,
    reuse_jacobian: bool = True,
    comm: MPI.Comm = MPI.COMM_WORLD,
    jit_options: dict | None = None,
    v_degree: int = 2,
    M_family: str = "P",
) -> Result:
    """Integrate one MMS case from the exact initial M to t_end; errors at the end."""
    start = time.perf_counter()
    if exact is None:  # on a fixed mesh, a flow with v.n = 0: no material enters
        exact = VortexSolution() if frame == "lagrangian" else VortexSolution.tangential()
    case = (nx, dt, t_end, scheme, M_degree, frame, linear, adaptive, tolerance, petsc_options, reuse_jacobian)
    scene = load_scene(raw=scene_table(*case, v_degree, M_family))
    domain = build_domain(scene.geometry, comm)
    pb = StepProblem(
        domain,
        model=scene.model,
        signal=scene.signal,
        discretisation=scene.discretisation,
        solver=scene.solver,
        scheme=scene.time.scheme,
        boundaries=dirichlet_entries(exact),
        constants={},
        jit_options=jit_options,
        sources=lambda model: sources(model, exact),
    )  # from the problem's own model
    err = ErrorForms(pb, exact)
    t0 = dolfinx.fem.Constant(domain.mesh, 0.0)  # (a Constant binds a uniform M to the mesh)
    pb.set_initial(M0, exact.shape(ufl.SpatialCoordinate(domain.mesh), t0))
    control = make_control(pb.scheme, [scene.time], [[]], comm)
    control.start(ONE, np.zeros(1), lambda: one_point(pb.state()))
    setup = time.perf_counter() - start
    w0 = time.perf_counter()
    t, e_solved, steps, its, lin = _integrate(pb, control, err)
    wall = time.perf_counter() - w0
    errors = {**e_solved, **err.of_state(t)}
    return Result(
        errors,
        pb.num_dofs,
        steps,
        its,
        lin,
        int(control.total_rejections[0]),
        wall,
        setup,
        {
            "nx": nx,
            "dt": dt,
            "t_end": t_end,
            "scheme": scheme,
            "M_family": M_family,
            "M_degree": M_degree,
            "v_degree": v_degree,
            "frame": frame,
            "linear": linear,
            "adaptive": adaptive,
            "tolerance": tolerance if adaptive else None,
            "ranks": comm.size,
            "jacobian_assemblies": pb.jacobian_policy.assembled,
        },
    )
