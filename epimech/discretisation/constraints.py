"""Linear multi-point constraints on the (v, p, M) unknowns, by reduction: u = P u_r.

Some dofs ("slaves") are tied to others ("masters"): u_s = a u_m. Periodicity in x ties every
field's dofs on x = L to those on x = 0; a rigid rotation of a free body is removed by tying
two velocity components (see :mod:`epimech.scene.loadings`). No multi-point-constraint package exists
for this DOLFINx 0.11 wheel, so the constraint is applied algebraically: the prolongation P
(one entry per row: identity for a free dof, a for a slave) maps reduced unknowns to full
ones, Newton solves P^T F(P u_r) = 0 with Jacobian P^T J P (PETSc PtAP), and the full vector is
P u_r. A periodic basis function is then the sum of its two halves, which is exactly the
periodic finite-element space. Works in parallel: masters are found by coordinates among the
owned dofs of all ranks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError

import dolfinx
from mpi4py import MPI
from petsc4py import PETSc

SubPath = tuple[int, ...]


class ConstraintError(EpimechError, ValueError):
    """A constraint whose master cannot be found or that conflicts with a Dirichlet condition."""


@dataclass(frozen=True)
class Tie:
    """u(slave_space at x) = coeff * u(master_space at to_master(x)) for every slave dof with where(x)."""

    slave_space: SubPath
    master_space: SubPath
    where: Callable[[np.ndarray], np.ndarray]  # (n, 2) coordinates -> bool mask
    to_master: Callable[[np.ndarray], np.ndarray]  # (n, 2) -> (n, 2)
    coeff: float = 1.0
    label: str = ""


def sub_dofs(W: dolfinx.fem.FunctionSpace, path: SubPath) -> tuple[np.ndarray, np.ndarray]:
    """Local indices in W of the owned dofs of the (scalar) sub-space at ``path``, and their coordinates."""
    S = W
    for i in path:
        S = S.sub(i)
    V, parent = S.collapse()
    x = V.tabulate_dof_coordinates()[:, :2]
    parent = (
        np.concatenate([np.asarray(a, dtype=np.int64) for a in parent])
        if isinstance(parent, list)
        else np.asarray(parent, dtype=np.int64)
    )
    n_own = W.dofmap.index_map.size_local * W.dofmap.index_map_bs
    own = parent < n_own
    return parent[own], x[own]


class ReducedSystem:
    """The prolongation P of a set of ties, and the Newton solve of P^T F(P u_r) = 0."""

    def __init__(
        self, W: dolfinx.fem.FunctionSpace, ties: Sequence[Tie], bc_dofs: np.ndarray, tol: float = 1e-8
    ) -> None:
        comm = W.mesh.comm
        self.comm = comm
        imap = W.dofmap.index_map
        bs = W.dofmap.index_map_bs
        n_own = imap.size_local * bs
        offset = imap.local_range[0] * bs
        slave_of = np.full(n_own, -1, dtype=np.int64)  # index into the tie list of this rank's slaves
        targets: list[tuple[int, np.ndarray, int]] = []  # (local dof, master position, tie index)
        self.counts: dict[str, int] = {}
        for k, tie in enumerate(ties):
            dofs, x = sub_dofs(W, tie.slave_space)
            mask = tie.where(x)
            for d, xm in zip(dofs[mask], tie.to_master(x[mask]), strict=True):
                if slave_of[d] >= 0:
                    raise ConstraintError(f"dof at {xm} is the slave of two constraints ({tie.label})")
                slave_of[d] = k
                targets.append((int(d), xm, k))
            self.counts[tie.label or f"tie{k}"] = int(comm.allreduce(int(mask.sum()), op=MPI.SUM))
        is_slave = slave_of >= 0
        if np.intersect1d(np.flatnonzero(is_slave), bc_dofs).size:
            raise ConstraintError("a constrained (slave) dof also has a Dirichlet condition")
        n_red = int((~is_slave).sum())
        red_offset = comm.exscan(n_red) or 0
        self.n_red_global = comm.allreduce(n_red, op=MPI.SUM)
        red_index = np.full(n_own, -1, dtype=np.int64)
        red_index[~is_slave] = red_offset + np.arange(n_red)
        self.free = ~is_slave

        # masters: owned non-slave dofs of each master space, gathered from all ranks
        cols = red_index.copy()
        vals = np.ones(n_own)
        trees: dict[SubPath, tuple[cKDTree | None, np.ndarray, np.ndarray]] = {}  # (tree, red. index, on a bc)
        bc_set = np.zeros(n_own, dtype=bool)
        bc_set[bc_dofs[bc_dofs < n_own]] = True
        for path in {t.master_space for t in ties}:
            dofs, x = sub_dofs(W, path)
            keep = ~is_slave[dofs]
            local = (x[keep], red_index[dofs[keep]], bc_set[dofs[keep]])
            parts = comm.allgather(local)
            X = np.concatenate([p[0] for p in parts])
            R = np.concatenate([p[1] for p in parts])
            B = np.concatenate([p[2] for p in parts])
            trees[path] = (cKDTree(X) if len(X) else None, R, B)
        for d, xm, k in targets:
            tree, R, B = trees[ties[k].master_space]
            dist, j = tree.query(xm) if tree is not None else (np.inf, -1)
            if dist > tol:
                raise ConstraintError(f"no master dof at {np.round(xm, 6)} for constraint '{ties[k].label}'")
            if B[j]:
                raise ConstraintError(f"the master of constraint '{ties[k].label}' has a Dirichlet condition")
            cols[d] = R[j]
            vals[d] = ties[k].coeff
        indptr = np.arange(n_own + 1, dtype=PETSc.IntType)
        self.P = PETSc.Mat().createAIJ(
            ((n_own, PETSc.DETERMINE), (n_red, self.n_red_global)),
            csr=(indptr, cols.astype(PETSc.IntType), vals),
            comm=comm,
        )
        self.P.assemble()
        self.n_own = n_own
        self.offset = offset
        self.Jr: PETSc.Mat | None = None

    def restrict(self, w: dolfinx.fem.Function, xr: PETSc.Vec) -> None:
        """Reduced vector of a full state that satisfies the constraints (its free dofs)."""
        xr.array[:] = w.x.array[: self.n_own][self.free]

    def prolong(self, xr: PETSc.Vec, x: PETSc.Vec) -> None:
        self.P.mult(xr, x)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def reduce_matrix(self, J: PETSc.Mat) -> PETSc.Mat:
        if self.Jr is None:
            self.Jr = J.ptap(self.P)
        else:
            J.ptap(self.P, result=self.Jr)
        return self.Jr


def periodic_x_ties(W: dolfinx.fem.FunctionSpace, fields: Sequence[SubPath], x0: float, x1: float) -> list[Tie]:
    """u(x1, y) = u(x0, y) for every scalar sub-space in ``fields`` (the sides x = x0, x = x1 need
    matching nodes, as on the structured rectangle)."""
    length = x1 - x0
    tol = 1e-10 * max(length, 1.0)
    return [
        Tie(
            path,
            path,
            lambda x: np.abs(x[:, 0] - x1) < tol,
            lambda x: np.column_stack([x[:, 0] - length, x[:, 1]]),
            1.0,
            f"periodic x {path}",
        )
        for path in fields
    ]


def nearest_dof_position(W: dolfinx.fem.FunctionSpace, path: SubPath, target: np.ndarray) -> np.ndarray:
    """Coordinates of the dof of ``path`` nearest to ``target`` (over all ranks)."""
    _, x = sub_dofs(W, path)
    if len(x):
        d = np.linalg.norm(x - target, axis=1)
        i = int(np.argmin(d))
        local = (float(d[i]), W.mesh.comm.rank)
        best = x[i]
    else:
        local, best = (np.inf, W.mesh.comm.rank), np.zeros(2)
    _, owner = W.mesh.comm.allreduce(local, op=MPI.MINLOC)
    return np.asarray(W.mesh.comm.bcast(best, root=owner))
