"""Function spaces: one mixed space for (v, p, M) (Taylor-Hood v P2-P1 or P3-P2; M continuous P1 or
P2, or cell-wise discontinuous DG0 or DG1, the space of the condensed solvers,
:mod:`epimech.discretisation.solvers.condensation`), M as (Mxx, Mxy, Myy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.physics.tensors import Expr, symmetric_from_components
from epimech.scene.choices import M_FAMILIES

import basix.ufl
import dolfinx
import ufl


@dataclass
class MixedSpace:
    """The mixed space and the index of each field in it (p absent in the compressible model)."""

    W: dolfinx.fem.FunctionSpace
    incompressible: bool
    v_degree: int
    M_degree: int
    M_family: str = "P"

    @property
    def cellwise_M(self) -> bool:
        """M is discontinuous (DG): its dofs belong to one cell each."""
        return self.M_family == "DG"

    @property
    def iv(self) -> int:
        return 0

    @property
    def ip(self) -> int | None:
        return 1 if self.incompressible else None

    @property
    def iM(self) -> int:
        return 2 if self.incompressible else 1

    def split(self, w: dolfinx.fem.Function | Expr) -> tuple[Expr, Expr | None, Expr]:
        """(v, p or None, M as a symmetric 2x2 tensor) of a mixed function or test function."""
        parts = ufl.split(w)
        p = parts[self.ip] if self.incompressible else None
        return parts[self.iv], p, symmetric_from_components(parts[self.iM])

    def split_components(self, w: dolfinx.fem.Function | Expr) -> tuple[Expr, Expr | None, Expr]:
        """As :meth:`split` but M as its 3 components (for test functions)."""
        parts = ufl.split(w)
        p = parts[self.ip] if self.incompressible else None
        return parts[self.iv], p, parts[self.iM]

    def collapse(self, i: int) -> dolfinx.fem.FunctionSpace:
        return self.W.sub(i).collapse()[0]

    def collapse_with_dofs(self, i: int) -> tuple[dolfinx.fem.FunctionSpace, np.ndarray]:
        """The collapsed sub-space i and, for each of its (unrolled) local dofs, the dof of W."""
        V, dofs = self.W.sub(i).collapse()
        return V, np.asarray(dofs, dtype=np.int32).ravel()


def mixed_space(
    mesh: dolfinx.mesh.Mesh, incompressible: bool, M_degree: int = 1, v_degree: int = 2, M_family: str = "P"
) -> MixedSpace:
    """``M_family``: ``"P"`` (continuous Lagrange, degree >= 1) or ``"DG"`` (discontinuous, degree >= 0)."""
    if M_family not in M_FAMILIES or (M_family == "P" and M_degree < 1):
        raise ValueError(f"M in {M_family}{M_degree}: expected P1, P2, DG0 or DG1")
    cell = mesh.basix_cell()
    Ve = basix.ufl.element("Lagrange", cell, v_degree, shape=(2,))
    Me = basix.ufl.element("Lagrange", cell, M_degree, shape=(3,), discontinuous=M_family == "DG")
    elements = [Ve]
    if incompressible:
        elements.append(basix.ufl.element("Lagrange", cell, v_degree - 1))
    elements.append(Me)
    W = dolfinx.fem.functionspace(mesh, basix.ufl.mixed_element(elements))
    return MixedSpace(W, incompressible, v_degree, M_degree, M_family)
