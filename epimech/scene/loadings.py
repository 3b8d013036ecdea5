"""Loadings: named experiments that set boundary conditions and time-dependent scene constants.

Each loading defines the same experiment twice (paper Sec. III):

- for the finite-element run: boundary entries (as in ``[[boundary]]``), point constraints that
  remove rigid-body modes, and whether the side boundaries x = 0, x = L are periodic;
- for the uniform-field run: :class:`UniformConstraints`, which components of
  grad v are prescribed and which stress components are (the rest is solved for).

Values are numbers or expressions of ``t`` and of the loading's named constants. This module is
dolfinx-free: a named constant is a number and a function of time; the discretisation turns it into
a ``dolfinx.fem.Constant`` (:func:`epimech.discretisation.boundaries.build_loading`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from epimech.scene.keys import BoundaryConfig, SceneError, Section, finite, gt_one, key, positive

Matrix = tuple[tuple[float, float], tuple[float, float]]

#: Unit tensors e_i (x) e_j, to write constraints C : A = value on a 2x2 tensor A.
XX: Matrix = ((1.0, 0.0), (0.0, 0.0))
XY: Matrix = ((0.0, 1.0), (0.0, 0.0))
YX: Matrix = ((0.0, 0.0), (1.0, 0.0))
YY: Matrix = ((0.0, 0.0), (0.0, 1.0))
SKEW: Matrix = ((0.0, 1.0), (-1.0, 0.0))  # C : L = L_xy - L_yx = -2 Omega_yx: rotation rate


@dataclass(frozen=True)
class UniformConstraints:
    """Linear constraints ``C : grad v = value`` and ``C : sigma = value`` of a uniform run.

    With the unknowns grad v (4 components) and, in the incompressible model, p (with the extra
    equation tr grad v = 0), there must be 4 constraints in all; :func:`check_count` says so.
    """

    velocity: tuple[tuple[Matrix, float | str], ...] = ()
    stress: tuple[tuple[Matrix, float | str], ...] = ()

    def check_count(self, kind: str) -> None:
        n = len(self.velocity) + len(self.stress)
        if n != 4:
            raise SceneError(f"loading.type = {kind!r}: {n} uniform constraints, 4 needed")


@dataclass(frozen=True)
class PointConstraint:
    """A velocity component ``slave`` pinned to 0 at the mesh node nearest to ``where(length, height)``."""

    where: tuple[float, float]  # fractions of the bounding box (length, height)
    slave: int


@dataclass(frozen=True)
class RotationConstraint:
    """No rigid rotation of a free body: L_xy = L_yx for the uniform flow v = L (x - x_c), read from
    the velocities at the mesh nodes nearest to ``first`` and ``second``, x_c the node nearest to
    ``centre`` (all fractions of the bounding box). The weights are computed from the nodes' actual
    positions (:func:`epimech.discretisation.constraints.rotation_tie`), so the tie is exact on any
    rectangle and on unstructured meshes, whatever the offsets of the two nodes from the centre."""

    centre: tuple[float, float] = (0.5, 0.5)
    first: tuple[float, float] = (0.75, 0.5)
    second: tuple[float, float] = (0.5, 0.75)


#: The pins of a free body's rigid-body modes, which no stress sees: the node nearest the centre of
#: the bounding box (both translations) and the rigid rotation (:class:`RotationConstraint`).
FREE_BODY_PINS: tuple[PointConstraint | RotationConstraint, ...] = (
    PointConstraint((0.5, 0.5), 0),
    PointConstraint((0.5, 0.5), 1),
    RotationConstraint(),
)


@dataclass(frozen=True)
class LoadingConstant:
    """A named constant of the loading's expressions: its value before the first step and at time t."""

    initial: float
    at: Callable[[float], float] | None = None  # None: the value never changes

    def value(self, t: float) -> float:
        return self.initial if self.at is None else self.at(t)


@dataclass(frozen=True)
class Loading:
    """Boundary entries (as in [[boundary]]), named constants for expressions, and breakpoints."""

    boundaries: tuple[BoundaryConfig, ...] = ()
    constants: Mapping[str, LoadingConstant] = field(default_factory=lambda: MappingProxyType({}))
    breakpoints: tuple[float, ...] = ()
    info: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    uniform: UniformConstraints | None = None
    points: tuple[PointConstraint | RotationConstraint, ...] = ()
    periodic_x: bool = False

    def values(self, t: float) -> dict[str, float]:
        """The named constants at the step's evaluation time ``t``."""
        return {k: c.value(t) for k, c in self.constants.items()}


def stretch(rate: float, ratio: float) -> Loading:
    """Uniaxial stretch at constant area (paper Fig. 3a): d_x v_x = rate until L_x = ratio L0, then held.

    The rectangle [0, L0]^2 keeps x = 0 (left) and y = 0 (bottom) fixed in the normal direction and
    slides along them; the right side moves with v_x = lam(t) x, the top is traction-free. The
    uniform flow v = lam(t) (x, -y) satisfies these conditions exactly; as a uniform run:
    d_x v_x = lam, d_y v_x = d_x v_y = 0, sigma_yy = 0.
    """
    t_stop = math.log(ratio) / rate

    def lam(t: float) -> float:
        # t is the step's evaluation time; a step ending at t_stop (backward Euler, BDF2: t = t_n+1)
        # still stretches: steps never straddle the breakpoint, so only t > t_stop is the hold
        return rate if t <= t_stop * (1.0 + 1e-12) else 0.0

    b = (
        BoundaryConfig(name="left", type="velocity", value=(0.0, "free")),
        BoundaryConfig(name="right", type="velocity", value=("lam * x", "free")),
        BoundaryConfig(name="bottom", type="velocity", value=("free", 0.0)),
        BoundaryConfig(name="top", type="free", value=None),
    )
    hom = UniformConstraints(velocity=((XX, "lam"), (XY, 0.0), (YX, 0.0)), stress=((YY, 0.0),))
    return Loading(
        b,
        MappingProxyType({"lam": LoadingConstant(0.0, lam)}),
        (t_stop,),
        MappingProxyType({"t_stop": t_stop, "rate": rate, "ratio": ratio}),
        hom,
    )


def contraction_elongation() -> Loading:
    """Active contraction-elongation of a free tissue (paper Sec. III B, Eqs. 24-28, Fig. 4).

    All sides are traction-free (no boundary is named, so any geometry works), so the stress is zero
    (isotropic: p absorbs the rest). A free body has rigid-body modes that no stress sees: the node
    nearest the centre of the bounding box is pinned (translations), and the rotation is removed by
    a :class:`RotationConstraint` through the nodes nearest (3/4, 1/2) and (1/2, 3/4) of the box,
    weighted by their actual offsets from the centre node, so that it reads L_xy = L_yx for any
    uniform flow on any box or mesh (a tie v_y(3/4, 1/2) = v_x(1/2, 3/4) would impose
    L_yx L_x = L_xy L_y, a rigid rotation Omega = D_xy (L_x - L_y)/(L_x + L_y) unless L_x = L_y).
    As a uniform run: sigma = 0 and L_xy = L_yx.
    """
    hom = UniformConstraints(velocity=((SKEW, 0.0),), stress=((XX, 0.0), (YY, 0.0), (XY, 0.0)))
    return Loading(uniform=hom, points=FREE_BODY_PINS)


def shear(sigma_b: float) -> Loading:
    """Plane Couette flow driven by a boundary shear stress (paper Sec. III C, Eqs. 29-30, Fig. 5).

    Traction (sigma_b, 0) on the top and (-sigma_b, 0) on the bottom, i.e. sigma_xy = sigma_b and
    sigma_yy = 0 there; the sides x = 0 and x = L are periodic; the centre node is pinned
    (translations). As a uniform run: d_x v_x = d_x v_y = 0 (periodicity), sigma_xy = sigma_b,
    sigma_yy = 0; gamma_dot = d_y v_x is solved for.
    """
    b = (
        BoundaryConfig(name="top", type="traction", value=("sigma_b", 0.0)),
        BoundaryConfig(name="bottom", type="traction", value=("-sigma_b", 0.0)),
    )
    hom = UniformConstraints(velocity=((XX, 0.0), (YX, 0.0)), stress=((XY, "sigma_b"), (YY, 0.0)))
    points = (PointConstraint((0.5, 0.5), 0), PointConstraint((0.5, 0.5), 1))
    return Loading(
        b,
        MappingProxyType({"sigma_b": LoadingConstant(float(sigma_b))}),
        (),
        MappingProxyType({"sigma_b": sigma_b}),
        hom,
        points,
        periodic_x=True,
    )


@dataclass(frozen=True)
class LoadingKind:
    """A loading.type: how to build it from [loading], and the constants its expressions provide."""

    build: Callable[[LoadingConfig], Loading]
    constants: tuple[str, ...] = ()


LOADINGS: Mapping[str, LoadingKind] = MappingProxyType(
    {
        "none": LoadingKind(lambda c: Loading()),
        "stretch": LoadingKind(lambda c: stretch(c.rate, c.ratio), ("lam",)),
        "contraction_elongation": LoadingKind(lambda c: contraction_elongation()),
        "shear": LoadingKind(lambda c: shear(c.sigma_b), ("sigma_b",)),
    }
)

#: The values of loading.type.
LOADING_TYPES: tuple[str, ...] = tuple(LOADINGS)


@dataclass(frozen=True, kw_only=True)
class LoadingConfig(Section):
    """The ``[loading]`` section: a named experiment (epimech.scene.loadings)."""

    type: str = key(
        "none",
        "'stretch': uniaxial stretch along x at rate `rate` until the length is "
        "`ratio` L0, then held (paper Fig. 3); 'contraction_elongation': traction-free tissue, active "
        "terms drive it (Fig. 4; rigid-body modes pinned); 'shear': plane Couette flow, traction "
        "(+-sigma_b, 0) on top/bottom, periodic in x (Fig. 5); 'none': only the [[boundary]] list",
        choices=LOADING_TYPES,
    )
    rate: float = key(1.0, "stretch rate lambda = d_x v_x while stretching", check=positive)
    ratio: float = key(5.0, "final length / initial length, a", check=gt_one)
    sigma_b: float = key(
        0.0, "shear loading: boundary shear stress sigma_b (sigma_xy on y = top, opposite on the bottom)", check=finite
    )


def loading_constant_names(kind: str) -> tuple[str, ...]:
    """The names that scene expressions may use under ``loading.type = kind``."""
    return LOADINGS[kind].constants if kind in LOADINGS else ()


def make_loading(*, loading: LoadingConfig) -> Loading:
    """The loading that ``[loading]`` describes (its constraint count checked)."""
    if loading.type not in LOADINGS:
        raise SceneError(f"loading.type = {loading.type!r} is not known (known: {sorted(LOADINGS)})")
    out = LOADINGS[loading.type].build(loading)
    if out.uniform is not None:
        out.uniform.check_count(loading.type)
    return out


def merged_boundaries(loading: Loading, user: Sequence[BoundaryConfig], kind: str) -> tuple[BoundaryConfig, ...]:
    """The loading's boundary entries plus the scene's [[boundary]] list; a boundary set twice is an error."""
    seen = {b.name for b in loading.boundaries}
    for b in user:
        if b.name in seen:
            raise SceneError(f"boundary '{b.name}' is set by loading.type = '{kind}' and again in [[boundary]]")
        seen.add(b.name)
        if loading.periodic_x and b.name in ("left", "right"):
            raise SceneError(f"boundary '{b.name}' is periodic under loading.type = '{kind}'; it takes no [[boundary]]")
    return (*loading.boundaries, *user)
