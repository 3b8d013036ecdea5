"""How the shape tensor is represented by the finite-element unknown (``model.formulation``).

The step (:mod:`epimech.discretisation.problem`) solves for a symmetric tensor field q (stored as its three
components) and discretises its Lagrange derivative in time. A formulation says

- how M is built from q (:meth:`shape`),
- which evolution equation q obeys, dq/dt = G(q, L, D_r) (:meth:`evolution`),
- the nodal value of q for a given SPD M (:meth:`unknown_from_shape`, initial data).

``direct``: q = M, G = (L - D_r) M + M (L - D_r)^T (Eq. 2). Nothing keeps M positive-definite:
a large step of an implicit scheme can produce an indefinite M (e.g. backward Euler on stretching
at lambda dt > 1/2), which the run then stops on.

``log`` (log-conformation): q = psi = log M, M = exp(psi) (closed form, :func:`epimech.physics.tensors.expm_sym`)
and G = :func:`epimech.physics.kinematics.log_shape_rate`, the same Eq. 2 written for log M. M is SPD for
every finite psi, so no iterate, step or interpolation between nodes can leave the cone; det M =
exp(tr psi) and tr psi evolves linearly (2 div v), so any linear scheme keeps it exactly where
div v = 0 pointwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epimech.discretisation.diagnostics import positive_definite_rows
from epimech.physics import kinematics
from epimech.physics.tensors import Expr, expm_sym
from epimech.scene.choices import FORMULATIONS


@dataclass(frozen=True)
class DirectFormulation:
    """The unknown is M itself."""

    name: str = "direct"
    is_direct: bool = True

    def shape(self, q: Expr) -> Expr:
        return q

    def evolution(self, q: Expr, M: Expr, L: Expr, Dr: Expr) -> Expr:
        return kinematics.shape_rate(M, L, Dr)

    def unknown_from_shape(self, m: np.ndarray) -> np.ndarray:
        return np.array(m, dtype=float, copy=True)


@dataclass(frozen=True)
class LogFormulation:
    """The unknown is psi = log M."""

    name: str = "log"
    is_direct: bool = False

    def shape(self, q: Expr) -> Expr:
        return expm_sym(q)

    def evolution(self, q: Expr, M: Expr, L: Expr, Dr: Expr) -> Expr:
        return kinematics.log_shape_rate(q, L, Dr)

    def unknown_from_shape(self, m: np.ndarray) -> np.ndarray:
        return log_spd_components(m)


def log_spd_components(m: np.ndarray) -> np.ndarray:
    """log M for rows (Mxx, Mxy, Myy) of SPD tensors, as rows (psi_xx, psi_xy, psi_yy).

    Closed form, the inverse of exp(psi) = e^s (cosh r I + sinh r / r psi'): s = ln(det M)/2,
    r = asinh(|M'| / sqrt(det M)), psi' = (r / sinh r) M' / sqrt(det M).
    """
    m = np.asarray(m, dtype=float).reshape(-1, 3)
    a, b, d = m[:, 0], m[:, 1], m[:, 2]
    if not positive_definite_rows(m).all():
        raise ValueError("log M needs a positive-definite M at every node")
    det = a * d - b * b
    sq = np.sqrt(det)
    h, k = 0.5 * (a - d), b  # M' = [[h, k], [k, -h]]
    nrm = np.hypot(h, k)
    r = np.arcsinh(nrm / sq)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(r > 1e-8, r / np.sinh(np.maximum(r, 1e-300)), 1.0 - r * r / 6.0) / sq
    s = 0.5 * np.log(det)
    return np.column_stack([s + f * h, f * k, s - f * h])


def make_formulation(name: str) -> DirectFormulation | LogFormulation:
    """The formulation a scene's ``model.formulation`` names."""
    if name == "direct":
        return DirectFormulation()
    if name == "log":
        return LogFormulation()
    raise ValueError(f"model.formulation = {name!r}: expected one of {FORMULATIONS}")
