"""Linear multi-point constraints on the (v, p, M) unknowns, by reduction: u = P u_r.

Some dofs ("slaves") are tied to others ("masters"): u_s = sum_k a_k u_mk. Periodicity in x ties
every field's dofs on x = L to those on x = 0; a rigid rotation of a free body is removed by tying
one velocity component to three others (:func:`rotation_tie`). No multi-point-constraint package
exists for this DOLFINx 0.11 wheel, so the constraint is applied algebraically: the prolongation P
(identity for a free dof, the a_k of its masters for a slave) maps reduced unknowns to full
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
class Master:
    """One term ``coeff * u(space at to_master(x))`` of a tie."""

    space: SubPath
    to_master: Callable[[np.ndarray], np.ndarray]  # (n, 2) slave coordinates -> (n, 2) master coordinates
    coeff: float = 1.0


@dataclass(frozen=True)
class Tie:
    """u(slave_space at x) = sum of its master terms, for every slave dof with where(x)."""

    slave_space: SubPath
    where: Callable[[np.ndarray], np.ndarray]  # (n, 2) coordinates -> bool mask
    masters: tuple[Master, ...]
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


class _MasterFinder:
    """The reduced column of the master dof at a position: owned non-slave dofs of each master space,
    gathered from all ranks (collective construction)."""

    def __init__(
        self,
        W: dolfinx.fem.FunctionSpace,
        paths: set[SubPath],
        is_slave: np.ndarray,
        red_index: np.ndarray,
        bc_set: np.ndarray,
        tol: float,
    ) -> None:
        self.tol = tol
        self.trees: dict[SubPath, tuple[cKDTree | None, np.ndarray, np.ndarray]] = {}  # (tree, red. index, on a bc)
        for path in sorted(paths):
            dofs, x = sub_dofs(W, path)
            keep = ~is_slave[dofs]
            parts = W.mesh.comm.allgather((x[keep], red_index[dofs[keep]], bc_set[dofs[keep]]))
            X = np.concatenate([p[0] for p in parts])
            R = np.concatenate([p[1] for p in parts])
            B = np.concatenate([p[2] for p in parts])
            self.trees[path] = (cKDTree(X) if len(X) else None, R, B)

    def column(self, path: SubPath, xm: np.ndarray, label: str) -> int:
        tree, R, B = self.trees[path]
        dist, j = tree.query(xm) if tree is not None else (np.inf, -1)
        if dist > self.tol:
            raise ConstraintError(f"no master dof at {np.round(xm, 6)} for constraint '{label}'")
        if B[j]:
            raise ConstraintError(f"the master of constraint '{label}' has a Dirichlet condition")
        return int(R[j])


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
        targets: list[tuple[int, np.ndarray, int]] = []  # (local dof, slave position, tie index)
        self.counts: dict[str, int] = {}
        for k, tie in enumerate(ties):
            dofs, x = sub_dofs(W, tie.slave_space)
            mask = tie.where(x)
            for d, xs in zip(dofs[mask], x[mask], strict=True):
                if slave_of[d] >= 0:
                    raise ConstraintError(f"dof at {xs} is the slave of two constraints ({tie.label})")
                slave_of[d] = k
                targets.append((int(d), xs, k))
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
        bc_set = np.zeros(n_own, dtype=bool)
        bc_set[bc_dofs[bc_dofs < n_own]] = True
        finder = _MasterFinder(W, {m.space for t in ties for m in t.masters}, is_slave, red_index, bc_set, tol)
        rows: list[dict[int, float]] = [{int(c): 1.0} for c in red_index]
        for d, xs, k in targets:
            rows[d] = {}
            for m in ties[k].masters:
                col = finder.column(m.space, m.to_master(xs[None, :])[0], ties[k].label)
                rows[d][col] = rows[d].get(col, 0.0) + m.coeff
        indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(PETSc.IntType)
        cols = np.array([c for r in rows for c in r], dtype=PETSc.IntType)
        vals = np.array([v for r in rows for v in r.values()], dtype=float)
        self.P = PETSc.Mat().createAIJ(
            ((n_own, PETSc.DETERMINE), (n_red, self.n_red_global)), csr=(indptr, cols, vals), comm=comm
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
            lambda x: np.abs(x[:, 0] - x1) < tol,
            (Master(path, lambda x: np.column_stack([x[:, 0] - length, x[:, 1]])),),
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


def rotation_coefficients(centre: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Weights (a, b) with a . v(first) + b . v(second) = L_xy - L_yx for every uniform flow
    v = L (x - centre): the rotation rate, exact for any two nodes not in line with the centre.

    With B = [first - centre, second - centre] (columns), a (first - c)^T + b (second - c)^T must be
    J = [[0, 1], [-1, 0]] (J : L = L_xy - L_yx), so [a b] = J B^-T. Returns (a_x, a_y, b_x, b_y).
    """
    B = np.column_stack([first - centre, second - centre])
    scale = float(np.linalg.norm(B[:, 0]) * np.linalg.norm(B[:, 1]))
    if scale == 0.0 or abs(float(np.linalg.det(B))) < 1e-6 * scale:
        raise ConstraintError(
            f"the rotation tie needs two nodes not in line with the centre {np.round(centre, 6)}; got "
            f"{np.round(first, 6)} and {np.round(second, 6)} (mesh too coarse?)"
        )
    J = np.array([[0.0, 1.0], [-1.0, 0.0]])
    return (J @ np.linalg.inv(B).T).T.reshape(4)


def _to_point(xm: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Every point (n, 2) mapped to ``xm`` (a master's ``to_master``)."""
    return lambda x: np.tile(xm, (len(x), 1))


def rotation_tie(W: dolfinx.fem.FunctionSpace, iv: int, nodes: Sequence[np.ndarray]) -> Tie:
    """L_xy = L_yx for the uniform flow through the velocity dofs at ``nodes`` = (centre, first, second)
    (:func:`rotation_coefficients`): the component with the largest weight is the slave of the other
    three. Exact on any mesh for v = D (x - centre), D symmetric; in the Lagrangian frame the weights
    stay those of the initial node positions, which is exact while the deformation gradient F is
    symmetric and commutes with D (a uniform run from an isotropic state, every tensor coaxial)."""
    centre, first, second = (np.asarray(p, dtype=float) for p in nodes)
    w = rotation_coefficients(centre, first, second)
    where = (first, first, second, second)
    k = int(np.argmax(np.abs(w)))
    masters = tuple(
        Master((iv, j % 2), _to_point(where[j]), float(-w[j] / w[k]))
        for j in range(4)
        if j != k and abs(w[j]) > 1e-12 * abs(w[k])
    )
    xs = where[k]
    label = f"rotation: v{'xy'[k % 2]}({xs[0]:.4g}, {xs[1]:.4g}) tied to the velocities at two nodes"
    return Tie((iv, k % 2), lambda x: np.isclose(x[:, 0], xs[0]) & np.isclose(x[:, 1], xs[1]), masters, label)
