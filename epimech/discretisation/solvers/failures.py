"""The outcome of one step and why it failed: SNES converged-reason names, and where a vector is not finite.

A failed Newton solve is reported with PETSc's reason name (``DIVERGED_FNORM_NAN``, ...) and, when
the residual or the iterate holds NaN/Inf, the field and the point of the first such entry
(collective: every rank gets the same answer). :class:`StepResult` is shared by the 2D step
(:mod:`epimech.discretisation.problem`) and the uniform path (:mod:`epimech.run.uniform.run`);
this module builds no PETSc forms, so the uniform path can import it cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epimech import _dolfinx  # noqa: F401

import dolfinx
from mpi4py import MPI
from petsc4py import PETSc

Reason = PETSc.SNES.ConvergedReason

#: The reason of a solve that raised (PETSc has no name for it).
PETSC_ERROR = -100

#: Reasons of the uniform path's own Newton (:mod:`epimech.run.uniform.run`), by PETSc's names.
NEWTON_CONVERGED = Reason.CONVERGED_SNORM_RELATIVE  # |du| <= rtol |u|
NEWTON_NAN = Reason.DIVERGED_FUNCTION_NANORINF
NEWTON_SINGULAR = Reason.DIVERGED_LINEAR_SOLVE
NEWTON_MAX_IT = Reason.DIVERGED_MAX_IT

#: PETSc's SNES converged/diverged reasons by value.
SNES_REASONS: dict[int, str] = {
    int(getattr(Reason, k)): k for k in dir(Reason) if k.isupper() and not k.startswith("_")
}
SNES_REASONS.setdefault(PETSC_ERROR, "PETSC_ERROR")

#: Names of the NaN/Inf-residual reason (renamed between PETSc versions).
NAN_REASONS = ("DIVERGED_FNORM_NAN", "DIVERGED_FUNCTION_NANORINF")

EXPLANATIONS = {
    **{n: "NaN or Inf in the residual" for n in NAN_REASONS},
    "DIVERGED_MAX_IT": "no convergence within snes_max_it iterations",
    "DIVERGED_LINE_SEARCH": "the line search failed",
    "DIVERGED_DTOL": "the residual grew beyond snes_divergence_tolerance",
    "DIVERGED_LINEAR_SOLVE": "the linear solve failed",
    "DIVERGED_FUNCTION_DOMAIN": "the residual is outside its domain",
    "DIVERGED_JACOBIAN_DOMAIN": "the Jacobian is outside its domain",
    "DIVERGED_TR_DELTA": "the trust region collapsed",
    "PETSC_ERROR": "PETSc raised an error",
}


def reason_name(reason: int) -> str:
    return SNES_REASONS.get(int(reason), f"reason {reason}")


@dataclass
class StepResult:
    """The outcome of one implicit step's Newton solve."""

    converged: bool
    iterations: int
    reason: int  # a PETSc.SNES.ConvergedReason (or PETSC_ERROR)
    detail: str = ""  # why it failed: the reason's name, and where a residual/iterate is not finite
    linear_iterations: int = 0  # Krylov iterations of the solve (1 per Newton iteration with LU)


@dataclass
class Location:
    """A dof: the field it belongs to and the point (current mesh coordinates) of its node."""

    field: str
    x: np.ndarray

    def __str__(self) -> str:
        return f"{self.field} at x = ({', '.join(f'{c:.4g}' for c in self.x)})"


class DofLocator:
    """Maps local dofs of a mixed space to (field name, node coordinates)."""

    def __init__(self, W: dolfinx.fem.FunctionSpace, names: list[str]) -> None:
        self.W = W
        self.parts = []
        for i, name in enumerate(names):
            V, dofs = W.sub(i).collapse()
            self.parts.append((name, V, np.asarray(dofs)))

    def first_nonfinite(self, values: np.ndarray) -> Location | None:
        """The first dof (lowest rank that has one) whose value in ``values`` (local array) is not finite."""
        comm = self.W.mesh.comm
        n_owned = self.W.dofmap.index_map.size_local * self.W.dofmap.index_map_bs
        bad = np.flatnonzero(~np.isfinite(values[:n_owned]))
        here = None
        if len(bad):
            j = int(bad[0])
            for name, V, dofs in self.parts:
                k = np.flatnonzero(dofs == j)
                if len(k):
                    bs = V.dofmap.index_map_bs
                    node = int(k[0]) // bs
                    x = V.tabulate_dof_coordinates()[node, :2]
                    comp = "" if bs == 1 else f"[{int(k[0]) % bs}]"
                    here = Location(name + comp, x)
                    break
        flag = comm.allreduce(comm.rank if here is not None else comm.size, op=MPI.MIN)
        if flag == comm.size:
            return None
        return comm.bcast(here, root=flag)


def first_nonfinite_node(f: dolfinx.fem.Function) -> np.ndarray | None:
    """Coordinates of the first node of ``f`` (owned, any rank) with a non-finite value, or None."""
    V = f.function_space
    comm = V.mesh.comm
    bs = V.dofmap.index_map_bs
    nloc = V.dofmap.index_map.size_local
    vals = f.x.array[: nloc * bs].reshape(nloc, bs)
    bad = np.flatnonzero(~np.all(np.isfinite(vals), axis=1))
    x = V.tabulate_dof_coordinates()[int(bad[0]), :2] if len(bad) else None
    owner = comm.allreduce(comm.rank if x is not None else comm.size, op=MPI.MIN)
    return None if owner == comm.size else comm.bcast(x, root=owner)


def format_point(x: np.ndarray) -> str:
    return "(" + ", ".join(f"{c:.4g}" for c in x) + ")"
