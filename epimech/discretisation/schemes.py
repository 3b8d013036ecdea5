"""Implicit time schemes as coefficient sets, so that switching scheme or dt never recompiles a form.

One step from t_n to t_n + dt solves, for M1 = M(t_n + dt) and the step velocity v,

    (a1 M1 + a0 M_n + am M_{n-1}) / dt = f(M_e, L),  M_e = alpha M1 + (1 - alpha) M_n,

where f is the right-hand side of Eq. 2 and L the velocity gradient on the configuration
x_e = x_n + dx_e at time t_n + alpha dt (alpha: the scheme's evaluation weight, not the cell angle
theta of Eq. 9). In the Lagrangian frame the material points move by

    dx_e = bv dt v + bd d,  dx_step = gv dt v + gd d,   d = x_n - x_{n-1}.

| scheme | a1, a0, am | alpha | bv, bd | gv, gd |
|---|---|---|---|---|
| backward Euler | 1, -1, 0 | 1 | 1, 0 | 1, 0 |
| implicit midpoint | 1, -1, 0 | 1/2 | 1/2, 0 | 1, 0 |
| BDF2 (step ratio w) | (1+2w)/(1+w), -(1+w), w^2/(1+w) | 1 | 1/a1, am/a1 | 1/a1, am/a1 |

The implicit midpoint rule keeps every quadratic invariant of the ODE; det M of a 2x2 tensor is
one, so det M is conserved to round-off where tr(L - D_r) = 0 (incompressible flow).
"""

from __future__ import annotations

from dataclasses import dataclass

from epimech import _dolfinx  # noqa: F401
from epimech.scene.choices import SCHEMES

import dolfinx

ORDER = {"midpoint": 2, "bdf2": 2, "backward_euler": 1}


@dataclass(frozen=True)
class Weights:
    a1: float
    a0: float
    am: float
    alpha: float
    bv: float
    bd: float
    gv: float
    gd: float


#: Variable-step BDF2 is zero-stable only for step ratios dt/dt_prev < 1 + sqrt(2) (the parasitic root
#: w^2/(1 + 2w) of its recursion exceeds 1 beyond); a larger ratio (e.g. the step after one clipped to
#: a loading breakpoint) takes a backward-Euler step instead.
BDF2_MAX_RATIO = 1.0 + 2.0**0.5 - 1e-6


def weights(scheme: str, dt: float, dt_prev: float | None) -> Weights:
    """Coefficients of one step; BDF2 starts with a backward-Euler step (``dt_prev`` None), and takes one
    where the step ratio would make it unstable (:data:`BDF2_MAX_RATIO`)."""
    if scheme == "backward_euler" or (scheme == "bdf2" and (dt_prev is None or dt > BDF2_MAX_RATIO * dt_prev)):
        return Weights(1.0, -1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0)
    if scheme == "midpoint":
        return Weights(1.0, -1.0, 0.0, 0.5, 0.5, 0.0, 1.0, 0.0)
    if scheme == "bdf2":
        assert dt_prev is not None  # the first step (no dt_prev) took the backward-Euler branch above
        w = dt / dt_prev
        a1, a0, am = (1 + 2 * w) / (1 + w), -(1 + w), w * w / (1 + w)
        return Weights(a1, a0, am, 1.0, 1.0 / a1, am / a1, 1.0 / a1, am / a1)
    raise ValueError(f"time.scheme = {scheme!r}: expected one of {SCHEMES}")


def step_rate(w, M1, M_n, M_nm1, dt):
    """The scheme's discrete rate (a1 M1 + a0 M_n + am M_{n-1}) / dt; ``w`` holds a1, a0, am (numbers or UFL)."""
    return (w.a1 * M1 + w.a0 * M_n + w.am * M_nm1) / dt


def evaluation_state(w, M1, M_n):
    """M_e = alpha M1 + (1 - alpha) M_n, where the scheme evaluates the right-hand side."""
    return w.alpha * M1 + (1.0 - w.alpha) * M_n


class SchemeConstants:
    """The scheme's coefficients, dt and t_n as DOLFINx Constants on a mesh."""

    names = ("a1", "a0", "am", "alpha", "bv", "bd", "gv", "gd")
    # one Constant per name (a field of :class:`Weights`), created in __init__ and set by set()
    a1: dolfinx.fem.Constant
    a0: dolfinx.fem.Constant
    am: dolfinx.fem.Constant
    alpha: dolfinx.fem.Constant
    bv: dolfinx.fem.Constant
    bd: dolfinx.fem.Constant
    gv: dolfinx.fem.Constant
    gd: dolfinx.fem.Constant

    def __init__(self, mesh: dolfinx.mesh.Mesh, scheme: str) -> None:
        if scheme not in SCHEMES:
            raise ValueError(f"time.scheme = {scheme!r}: expected one of {SCHEMES}")
        self.scheme = scheme
        self.dt = dolfinx.fem.Constant(mesh, 0.0)
        self.t = dolfinx.fem.Constant(mesh, 0.0)  # t_n, start of the step
        for n in self.names:
            setattr(self, n, dolfinx.fem.Constant(mesh, 0.0))

    def set(self, t: float, dt: float, dt_prev: float | None) -> Weights:
        w = weights(self.scheme, dt, dt_prev)
        self.t.value = t
        self.dt.value = dt
        for n in self.names:
            getattr(self, n).value = getattr(w, n)
        return w

    @property
    def t_eval(self):
        """t_n + alpha dt (UFL), the time at which f and the loads are evaluated."""
        return self.t + self.alpha * self.dt
