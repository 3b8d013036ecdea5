"""The weak form of one time step: the monolithic (v, p, q) residual, as one pure function.

On the mesh at t_n, pulled back from the evaluation configuration x_e (:mod:`epimech.discretisation.forms.frames`),
for test functions (w, r, N):

    force balance (Eq. 17):  int sigma(L, M_e, p) : grad_e w  dx_e - int f_ex . w dx_e - int t . w  ds_e = 0
    incompressibility:       -int r tr L  dx_e = 0          (div v = 0, the incompressible model of Eq. B15)
    kinematics (Eq. 2):      int R_M(q1, q_n, q_{n-1}, L) : N~  dx_n  (+ inflow on a fixed mesh) = 0

with sigma = sigma_e + sigma_p (Eqs. 10, A3, 15), f_ex = -xi v (Eq. 17), D_r from Eq. 16, R_M the
time-discretised shape equation (:mod:`epimech.discretisation.forms.shape_equation`), q the
formulation's shape unknown (M or log M), q_e = alpha q1 + (1 - alpha) q_n, M_e = M(q_e), and N~ the
frame's test function of the M equation (SUPG on a fixed mesh). Optional
:class:`~epimech.discretisation.forms.sources.Sources` add a body force, tractions and a source of the M
equation (manufactured solutions).
"""

from __future__ import annotations

from dataclasses import dataclass

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import Boundaries
from epimech.discretisation.forms.formulations import DirectFormulation, LogFormulation
from epimech.discretisation.forms.frames import Frame
from epimech.discretisation.forms.schemes import SchemeConstants, evaluation_state
from epimech.discretisation.forms.shape_equation import shape_equation
from epimech.discretisation.forms.sources import Sources
from epimech.discretisation.forms.spaces import MixedSpace
from epimech.physics.model import Fluxes, TissueModel
from epimech.physics.tensors import Expr, components_from_symmetric, symmetric_from_components
from geometry import Domain

import dolfinx
import ufl


@dataclass(frozen=True)
class StepFields:
    """The functions one step's residual is written in: the iterate w = (v, p, q1), the shape unknown
    at t_n and t_{n-1}, and the inflow state M_in at t_n and t_n + dt (components, fixed mesh)."""

    w: dolfinx.fem.Function
    q_n: dolfinx.fem.Function
    q_nm1: dolfinx.fem.Function
    M_in0: dolfinx.fem.Constant
    M_in1: dolfinx.fem.Constant


@dataclass(frozen=True)
class StepForm:
    """The residual and the quantities of the step it is written in (for diagnostics)."""

    residual: ufl.Form
    v: Expr
    p: Expr | None
    q1: Expr
    M1: Expr  # M at t_n + dt
    M_e: Expr  # M where the scheme evaluates the physics
    L: Expr  # velocity gradient on x_e
    fluxes: Fluxes
    sigma: Expr


def step_residual(
    *,
    model: TissueModel,
    frame: Frame,
    space: MixedSpace,
    scheme: SchemeConstants,
    formulation: DirectFormulation | LogFormulation,
    fields: StepFields,
    domain: Domain,
    boundaries: Boundaries,
    sources: Sources | None = None,
    quadrature_degree: int,
) -> StepForm:
    """The residual F(w) of one step (see the module docstring); its Jacobian is ``ufl.derivative``."""
    mesh = domain.mesh
    v, p, q1 = space.split(fields.w)
    w_t, r_t, N_t = space.split_components(ufl.TestFunction(space.W))
    q0, qm = symmetric_from_components(fields.q_n), symmetric_from_components(fields.q_nm1)
    M_e = formulation.shape(evaluation_state(scheme, q1, q0))
    L = frame.velocity_gradient(v)
    fluxes = model.fluxes(L, M_e)
    sigma = fluxes.stress(p)
    x_e, t_e = frame.position(), scheme.t_eval
    metadata = {"quadrature_degree": quadrature_degree}
    dx = ufl.Measure("dx", domain=mesh, metadata=metadata)
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=domain.facet_tags, metadata=metadata)
    Je, dA = frame.volume_factor(), frame.surface_factor()
    sources = sources if sources is not None else Sources()

    # force balance (Eq. 17), on x_e
    R = ufl.inner(sigma, frame.grad(w_t)) * Je * dx
    f_ex = model.external_force(v)
    if f_ex is not None:
        R -= ufl.inner(f_ex, w_t) * Je * dx
    if domain.facet_tags is not None:
        for tag, traction in boundaries.traction:
            R -= ufl.inner(traction, w_t) * dA * ds(tag)
    if space.incompressible:
        R -= r_t * ufl.tr(L) * Je * dx
    if sources.force is not None:
        R -= ufl.inner(sources.force(x_e, t_e), w_t) * Je * dx
    for name, g in sources.traction.items():
        R -= ufl.inner(g(x_e, t_e, frame.normal()), w_t) * dA * ds(domain.boundary_id(name))

    # kinematics (Eq. 2), time-discretised, in the frame's material rate
    R_M = shape_equation(
        scheme,
        q1,
        q0,
        qm,
        scheme.dt,
        L,
        fluxes.Dr,
        formulation=formulation,
        material_rate=lambda rate, q_e: frame.material_rate(rate, q_e, v),
    )
    if sources.shape is not None:
        if not formulation.is_direct:
            raise ValueError("a source of dM/dt (Sources.shape) needs model.formulation = 'direct'")
        R_M = R_M - sources.shape(x_e, t_e)
    R += ufl.inner(components_from_symmetric(R_M), frame.shape_test(N_t, v)) * dx
    # material entering a fixed mesh carries M_in (evaluated like M_e); the weak inflow condition
    # compares M itself for both formulations (M_e = M_in <=> q_e = q(M_in))
    M_in = evaluation_state(scheme, symmetric_from_components(fields.M_in1), symmetric_from_components(fields.M_in0))
    inflow = frame.inflow(components_from_symmetric(M_e - M_in), N_t, v)
    if inflow is not None:
        R += inflow * ufl.Measure("ds", domain=mesh, metadata=metadata)
    return StepForm(R, v, p, q1, formulation.shape(q1), M_e, L, fluxes, sigma)
