"""Loadings: named experiments that set boundary conditions and time-dependent scene constants.

Each loading defines the same experiment twice (paper Sec. III):

- for the finite-element run: boundary entries (as in ``[[boundary]]``), point constraints that
  remove rigid-body modes, and whether the side boundaries x = 0, x = L are periodic;
- for the homogeneous (uniform-field) run: :class:`HomogeneousConstraints`, which components of
  grad v are prescribed and which stress components are (the rest is solved for).

Values are numbers or expressions of ``t`` and of the loading's named constants.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from epimech import _dolfinx  # noqa: F401
import dolfinx

from epimech.scene.schema import SceneError

Matrix = tuple[tuple[float, float], tuple[float, float]]

#: Unit tensors e_i (x) e_j, to write constraints C : A = value on a 2x2 tensor A.
XX: Matrix = ((1.0, 0.0), (0.0, 0.0))
XY: Matrix = ((0.0, 1.0), (0.0, 0.0))
YX: Matrix = ((0.0, 0.0), (1.0, 0.0))
YY: Matrix = ((0.0, 0.0), (0.0, 1.0))
SKEW: Matrix = ((0.0, 1.0), (-1.0, 0.0))  # C : L = L_xy - L_yx = -2 Omega_yx: rotation rate


@dataclass(frozen=True)
class HomogeneousConstraints:
    """Linear constraints ``C : grad v = value`` and ``C : sigma = value`` of a uniform run.

    With the unknowns grad v (4 components) and, in the incompressible model, p (with the extra
    equation tr grad v = 0), there must be 4 constraints in all; :func:`check_count` says so.
    """

    velocity: tuple[tuple[Matrix, float | str], ...] = ()
    stress: tuple[tuple[Matrix, float | str], ...] = ()

    def check_count(self, kind: str) -> None:
        n = len(self.velocity) + len(self.stress)
        if n != 4:
            raise SceneError(f"loading.type = {kind!r}: {n} homogeneous constraints, 4 needed")


@dataclass(frozen=True)
class PointConstraint:
    """A velocity condition at the mesh node nearest to ``where(length, height)``.

    ``slave`` is the velocity component constrained; with ``master`` None it is pinned to 0,
    otherwise it equals the component ``master`` at the node nearest ``master_where`` (a
    multi-point constraint, used to forbid a rigid rotation).
    """

    where: tuple[float, float]  # fractions of (length, height)
    slave: int
    master: int | None = None
    master_where: tuple[float, float] | None = None


@dataclass
class Loading:
    """Boundary entries (as in [[boundary]]), named constants for expressions, and breakpoints."""

    boundaries: list[dict[str, Any]] = field(default_factory=list)
    constants: dict[str, dolfinx.fem.Constant] = field(default_factory=dict)
    breakpoints: list[float] = field(default_factory=list)
    update: Callable[[float], None] = lambda t: None  # called with t_n + theta dt before each step
    info: dict[str, Any] = field(default_factory=dict)
    homogeneous: HomogeneousConstraints | None = None
    points: list[PointConstraint] = field(default_factory=list)
    periodic_x: bool = False

    def values(self) -> dict[str, float]:
        """The current numbers of the named constants."""
        return {k: float(c.value) for k, c in self.constants.items()}


def stretch(mesh: dolfinx.mesh.Mesh, rate: float, ratio: float) -> Loading:
    """Uniaxial stretch at constant area (paper Fig. 3a): d_x v_x = rate until L_x = ratio L0, then held.

    The rectangle [0, L0]^2 keeps x = 0 (left) and y = 0 (bottom) fixed in the normal direction and
    slides along them; the right side moves with v_x = lam(t) x, the top is traction-free. The
    uniform flow v = lam(t) (x, -y) satisfies these conditions exactly; as a uniform run:
    d_x v_x = lam, d_y v_x = d_x v_y = 0, sigma_yy = 0.
    """
    lam = dolfinx.fem.Constant(mesh, 0.0)
    t_stop = math.log(ratio) / rate

    def update(t: float) -> None:
        # t is the step's evaluation time; a step ending at t_stop (backward Euler, BDF2: t = t_n+1)
        # still stretches: steps never straddle the breakpoint, so only t > t_stop is the hold
        lam.value = rate if t <= t_stop * (1.0 + 1e-12) else 0.0

    b = [
        {"name": "left", "type": "velocity", "value": [0.0, "free"]},
        {"name": "right", "type": "velocity", "value": ["lam * x", "free"]},
        {"name": "bottom", "type": "velocity", "value": ["free", 0.0]},
        {"name": "top", "type": "free", "value": None},
    ]
    hom = HomogeneousConstraints(velocity=((XX, "lam"), (XY, 0.0), (YX, 0.0)), stress=((YY, 0.0),))
    return Loading(b, {"lam": lam}, [t_stop], update, {"t_stop": t_stop, "rate": rate, "ratio": ratio}, hom)


def contraction_elongation(mesh: dolfinx.mesh.Mesh) -> Loading:
    """Active contraction-elongation of a free tissue (paper Sec. III B, Eqs. 24-29, Fig. 4).

    All sides are traction-free (no boundary is named, so any geometry works), so the stress is zero
    (isotropic: p absorbs the rest). A free body has rigid-body modes that no stress sees: the node
    nearest the centre of the bounding box is pinned (translations) and d_x v_y = d_y v_x is imposed
    between the nodes nearest (3/4, 1/2) and (1/2, 3/4) of the box, as
    v_y(3/4, 1/2) = v_x(1/2, 3/4) (rotation). Both conditions hold exactly for the uniform,
    rotation-free flow v = D (x - x_c), D symmetric, and stay so as the nodes move with it.
    As a uniform run: sigma = 0 and L_xy = L_yx.
    """
    hom = HomogeneousConstraints(velocity=((SKEW, 0.0),), stress=((XX, 0.0), (YY, 0.0), (XY, 0.0)))
    points = [PointConstraint((0.5, 0.5), 0), PointConstraint((0.5, 0.5), 1),
              PointConstraint((0.75, 0.5), 1, master=0, master_where=(0.5, 0.75))]
    return Loading([], {}, [], lambda t: None, {}, hom, points)


def shear(mesh: dolfinx.mesh.Mesh, sigma_b: float) -> Loading:
    """Plane Couette flow driven by a boundary shear stress (paper Sec. III C, Eqs. 30-31, Fig. 5).

    Traction (sigma_b, 0) on the top and (-sigma_b, 0) on the bottom, i.e. sigma_xy = sigma_b and
    sigma_yy = 0 there; the sides x = 0 and x = L are periodic; the centre node is pinned
    (translations). As a uniform run: d_x v_x = d_x v_y = 0 (periodicity), sigma_xy = sigma_b,
    sigma_yy = 0; gamma_dot = d_y v_x is solved for.
    """
    sb = dolfinx.fem.Constant(mesh, float(sigma_b))
    b = [{"name": "top", "type": "traction", "value": ["sigma_b", 0.0]},
         {"name": "bottom", "type": "traction", "value": ["-sigma_b", 0.0]}]
    hom = HomogeneousConstraints(velocity=((XX, 0.0), (YX, 0.0)), stress=((XY, "sigma_b"), (YY, 0.0)))
    points = [PointConstraint((0.5, 0.5), 0), PointConstraint((0.5, 0.5), 1)]
    return Loading(b, {"sigma_b": sb}, [], lambda t: None, {"sigma_b": sigma_b}, hom, points, periodic_x=True)


LOADINGS: dict[str, Callable[[dolfinx.mesh.Mesh, Mapping[str, Any]], Loading]] = {
    "none": lambda mesh, c: Loading(),
    "stretch": lambda mesh, c: stretch(mesh, c["rate"], c["ratio"]),
    "contraction_elongation": lambda mesh, c: contraction_elongation(mesh),
    "shear": lambda mesh, c: shear(mesh, c["sigma_b"]),
}


def build_loading(loading: Mapping[str, Any], mesh: dolfinx.mesh.Mesh) -> Loading:
    kind = loading["type"]
    if kind not in LOADINGS:
        raise SceneError(f"loading.type = {kind!r} is not known (known: {sorted(LOADINGS)})")
    out = LOADINGS[kind](mesh, loading)
    if out.homogeneous is not None:
        out.homogeneous.check_count(kind)
    return out


def merged_boundaries(loading: Loading, user: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    """The loading's boundary entries plus the scene's [[boundary]] list; a boundary set twice is an error."""
    seen = {b["name"] for b in loading.boundaries}
    for b in user:
        if b["name"] in seen:
            raise SceneError(f"boundary '{b['name']}' is set by loading.type = '{kind}' and again in [[boundary]]")
        seen.add(b["name"])
        if loading.periodic_x and b["name"] in ("left", "right"):
            raise SceneError(f"boundary '{b['name']}' is periodic under loading.type = '{kind}'; it takes no [[boundary]]")
    return loading.boundaries + list(user)
