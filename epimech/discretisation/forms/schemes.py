"""Implicit time schemes as objects: each declared once with its order, history, weights and error constant.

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

Every caller (the finite-element step, the uniform batch, step control, the adaptive error
estimate) asks a :class:`Scheme` for what it needs: :meth:`Scheme.weights` (one step),
:meth:`Scheme.weight_rows` (one row per point of a batch, from the same function), its ``order``,
whether it keeps a history (``history``: steps before t_n it uses; a multistep history is dropped at a
loading breakpoint) and its local error constant (:meth:`Scheme.corrector_error`). A new scheme is
one subclass registered in :data:`SCHEME_TABLE`; nothing else compares scheme names.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.scene.choices import SCHEMES

import dolfinx


class Weights(NamedTuple):
    """The coefficients of one step (the table above)."""

    a1: float
    a0: float
    am: float
    alpha: float
    bv: float
    bd: float
    gv: float
    gd: float


#: The names of :class:`Weights`, in the order of :meth:`Scheme.weight_rows`' columns.
WEIGHT_NAMES: tuple[str, ...] = Weights._fields

#: Variable-step BDF2 is zero-stable only for step ratios dt/dt_prev < 1 + sqrt(2) (the parasitic root
#: w^2/(1 + 2w) of its recursion exceeds 1 beyond); a larger ratio (e.g. the step after one clipped to
#: a loading breakpoint) takes a backward-Euler step instead.
BDF2_MAX_RATIO = 1.0 + 2.0**0.5 - 1e-6

#: Above this many points, :meth:`Scheme.weight_rows` evaluates the weights once per distinct step pair.
MANY_POINTS = 32

_BACKWARD_EULER = Weights(1.0, -1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0)


class Scheme:
    """One implicit scheme: ``name`` (the ``time.scheme`` choice), ``order`` p, ``history`` (accepted
    steps before t_n that a step uses) and its weights."""

    name: str = ""
    order: int = 1
    history: int = 0

    def weights(self, dt: float, dt_prev: float | None) -> Weights:
        """Coefficients of one step of size dt after one of dt_prev (None: none, the start or a breakpoint)."""
        raise NotImplementedError

    def weight_rows(self, dt: np.ndarray, dt_prev: np.ndarray) -> np.ndarray:
        """:meth:`weights` for each point of a batch, one row of :data:`WEIGHT_NAMES` per point
        (``dt_prev`` NaN: none); for many points computed once per distinct (dt, dt_prev)."""
        pairs = np.stack([np.asarray(dt, dtype=float), np.where(np.isnan(dt_prev), -1.0, dt_prev)], axis=1)
        if len(pairs) <= MANY_POINTS:
            return self._rows(pairs)
        uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
        return self._rows(uniq)[inverse.ravel()]

    def _rows(self, pairs: np.ndarray) -> np.ndarray:
        return np.array([self.weights(a, b if b > 0 else None) for a, b in pairs.tolist()])

    def corrector_error(self, h: float, h_prev: float | None) -> float:
        """The error of one step on y = (t - t_{n+1})^(p+1) with exact history (t_{n+1} = 0): the
        corrector constant of Milne's device (:mod:`epimech.run.stepping.adaptive`), here that of the
        linear multistep formula the weights define."""
        p = self.order
        w = self.weights(h, h_prev)
        ym = (-h - h_prev) ** (p + 1) if h_prev is not None else 0.0
        return (w.a0 * (-h) ** (p + 1) + w.am * ym) / w.a1  # the step's rate term h y'(0) vanishes


class BackwardEuler(Scheme):
    name, order = "backward_euler", 1

    def weights(self, dt: float, dt_prev: float | None) -> Weights:
        return _BACKWARD_EULER


class Midpoint(Scheme):
    name, order = "midpoint", 2

    def weights(self, dt: float, dt_prev: float | None) -> Weights:
        return Weights(1.0, -1.0, 0.0, 0.5, 0.5, 0.0, 1.0, 0.0)

    def corrector_error(self, h: float, h_prev: float | None) -> float:
        """A Runge-Kutta method: the trapezoidal constant, which the midpoint rule's local error equals
        on linear autonomous problems (-h^3/12 on y = t^3)."""
        p = self.order
        return -((-h) ** (p + 1) + 0.5 * h * (p + 1) * (-h) ** p)  # y(-h) + h (y'(-h) + y'(0)) / 2, y'(0) = 0


class BDF2(Scheme):
    name, order, history = "bdf2", 2, 1

    def weights(self, dt: float, dt_prev: float | None) -> Weights:
        """Variable-step BDF2; a backward-Euler step without history or beyond :data:`BDF2_MAX_RATIO`."""
        if dt_prev is None or dt > BDF2_MAX_RATIO * dt_prev:
            return _BACKWARD_EULER
        w = dt / dt_prev
        a1, a0, am = (1 + 2 * w) / (1 + w), -(1 + w), w * w / (1 + w)
        return Weights(a1, a0, am, 1.0, 1.0 / a1, am / a1, 1.0 / a1, am / a1)


#: The schemes by name (the names are scene.choices.SCHEMES, which a test keeps equal to this table).
SCHEME_TABLE: dict[str, Scheme] = {s.name: s for s in (Midpoint(), BDF2(), BackwardEuler())}


def scheme(name: str) -> Scheme:
    """The scheme called ``name`` (a ``time.scheme`` choice)."""
    try:
        return SCHEME_TABLE[name]
    except KeyError:
        raise ValueError(f"time.scheme = {name!r}: expected one of {SCHEMES}") from None


def weights(name: str, dt: float, dt_prev: float | None) -> Weights:
    """:meth:`Scheme.weights` of the scheme called ``name``."""
    return scheme(name).weights(dt, dt_prev)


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

    def __init__(self, mesh: dolfinx.mesh.Mesh, name: str) -> None:
        self.scheme = scheme(name)
        self.dt = dolfinx.fem.Constant(mesh, 0.0)
        self.t = dolfinx.fem.Constant(mesh, 0.0)  # t_n, start of the step
        for n in self.names:
            setattr(self, n, dolfinx.fem.Constant(mesh, 0.0))

    def set(self, t: float, dt: float, dt_prev: float | None) -> Weights:
        w = self.scheme.weights(dt, dt_prev)
        self.t.value = t
        self.dt.value = dt
        for n in self.names:
            getattr(self, n).value = getattr(w, n)
        return w

    @property
    def t_eval(self):
        """t_n + alpha dt (UFL), the time at which f and the loads are evaluated."""
        return self.t + self.alpha * self.dt
