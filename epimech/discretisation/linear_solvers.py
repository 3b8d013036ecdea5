"""The linear solver of each Newton iteration: MUMPS (default) or GMRES with a Schur fieldsplit.

``solver.linear = "mumps"``: LU by MUMPS, robust and fastest up to ~1e5 dofs.

``solver.linear = "fieldsplit"``: for large meshes. The unknowns split into v and s = (p, M):

    J = [[A_vv, A_vs], [A_sv, A_ss]],   S = A_ss - A_sv A_vv^-1 A_vs

right-preconditioned GMRES on J with the lower block-triangular factor of J (PCFIELDSPLIT,
Schur) built from a preconditioning matrix P that differs from J in two blocks:

- v: P_vv = A_vv + (eta/2) int div v div w. The incompressible model's viscous stress is
  eta D'(v), whose operator is not elliptic (every v = (Re f, Im f) with f holomorphic has
  D' = 0; along a traction-free boundary A_vv has near-null modes), so neither AMG nor the Schur
  complement can work with A_vv itself; eta D(v) (Korn) is elliptic, equal to eta D' on
  divergence-free fields. P_vv^-1 is one V-cycle of smoothed-aggregation AMG (gamg, the wheel
  has no hypre; SOR smoothing), block size 2 and the rigid-body modes as near-nullspace.
- s: P_ss = blockdiag(-Q_p / eta, A_MM) (Jacobi), with Q_p the pressure mass matrix: for Stokes
  -B P_vv^-1 B^T is spectrally equivalent to -Q_p / eta uniformly in h, and
  A_MM = (a1/dt) Q_M + O(1) (the M equation is a local ODE) dominates A_MM - A_Mv A_vv^-1 A_vM for
  dt below the viscous time eta / |sigma_e|.

P is J plus the assembled added blocks (one copy and one axpy after each Jacobian; the blocks
are reassembled after the mesh moves). Only the preconditioner differs from Newton with LU: the
converged solutions agree to the Newton tolerance. PETSc options under the problem's prefix
override the defaults here; the index sets are attached after ``setFromOptions`` (they cannot be
given as options). Measured iteration counts and costs: benchmarks/solver_scaling.py.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.spaces import MixedSpace
from epimech.scene.choices import LINEAR_SOLVERS

import dolfinx
import dolfinx.fem.petsc
import ufl
from petsc4py import PETSc

MUMPS_OPTIONS: dict[str, Any] = {
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
    "mat_mumps_icntl_14": 200,
}

FIELDSPLIT_OPTIONS: dict[str, Any] = {
    "ksp_type": "gmres",
    "ksp_pc_side": "right",
    "ksp_rtol": 1e-8,
    "ksp_atol": 1e-14,
    "ksp_max_it": 500,
    "ksp_gmres_restart": 200,
    "pc_type": "fieldsplit",
    "pc_fieldsplit_type": "schur",
    "pc_fieldsplit_schur_fact_type": "lower",
    "pc_fieldsplit_schur_precondition": "a11",
    "fieldsplit_v_ksp_type": "preonly",
    "fieldsplit_v_pc_type": "gamg",
    "fieldsplit_v_pc_gamg_type": "agg",
    "fieldsplit_v_pc_gamg_agg_nsmooths": 1,
    "fieldsplit_v_pc_gamg_threshold": 0.02,
    "fieldsplit_v_pc_gamg_reuse_interpolation": True,
    "fieldsplit_v_mg_levels_ksp_type": "richardson",
    "fieldsplit_v_mg_levels_pc_type": "sor",
    "fieldsplit_v_mg_levels_ksp_max_it": 1,
    "fieldsplit_s_ksp_type": "preonly",
    "fieldsplit_s_pc_type": "jacobi",
}


def default_options(linear: str) -> dict[str, Any]:
    if linear == "mumps":
        return dict(MUMPS_OPTIONS)
    if linear == "fieldsplit":
        return dict(FIELDSPLIT_OPTIONS)
    raise ValueError(f"solver.linear = {linear!r}: expected one of {LINEAR_SOLVERS}")


def owned_global(W: dolfinx.fem.FunctionSpace, local: np.ndarray) -> np.ndarray:
    """Global indices of the owned entries of ``local`` (dofs of the mixed space, block size 1), in order."""
    im = W.dofmap.index_map
    assert W.dofmap.index_map_bs == 1
    local = np.asarray(local, dtype=np.int32)
    local = local[local < im.size_local]
    return im.local_to_global(local).astype(PETSc.IntType)


class SchurFieldSplit:
    """The v | (p, M) split, the near-nullspace and the preconditioning matrix P of a SNES."""

    def __init__(
        self,
        space: MixedSpace,
        A: PETSc.Mat,
        jacobian_ctx: Mapping[str, Any],
        viscosity: float,
        bcs: list[dolfinx.fem.DirichletBC],
        graddiv: float = 0.5,
    ) -> None:
        W = space.W
        comm = W.mesh.comm
        self.A = A
        Vv, v_dofs = space.collapse_with_dofs(space.iv)
        # v in node-major order (x, y of a node consecutive: block size 2 for gamg)
        is_v = PETSc.IS().createGeneral(owned_global(W, v_dofs), comm=comm)
        is_v.setBlockSize(2)
        rest = np.setdiff1d(np.arange(W.dofmap.index_map.size_local, dtype=np.int32), v_dofs)
        is_s = PETSc.IS().createGeneral(owned_global(W, rest), comm=comm)
        is_v.compose("nearnullspace", self._rigid_modes(Vv, v_dofs, W, comm))
        self.is_v, self.is_s = is_v, is_s
        # the preconditioning blocks added to J: -Q_p / eta (pressure), gamma div v div w (velocity);
        # zero rows/columns at Dirichlet dofs
        v, p = space.split(ufl.TrialFunction(W))[:2]
        w, q = space.split(ufl.TestFunction(W))[:2]
        self.gamma = dolfinx.fem.Constant(W.mesh, graddiv * viscosity)
        extra = self.gamma * ufl.div(v) * ufl.div(w) * ufl.dx
        if p is not None and q is not None:  # incompressible: a pressure field
            extra += -(1.0 / viscosity) * p * q * ufl.dx
        self.extra_form = dolfinx.fem.form(extra)
        self.Q = dolfinx.fem.petsc.create_matrix(self.extra_form)
        ctx = dict(jacobian_ctx)
        self.P = dolfinx.fem.petsc.create_matrix(ctx["jacobian"])  # J's sparsity, fixed by one assembly
        dolfinx.fem.petsc.assemble_matrix(self.P, ctx["jacobian"], bcs, diag=1.0)
        self.P.assemble()

        self.ctx, self.bcs = ctx, bcs
        self.stale = True  # Q is assembled on the mesh at t_n: again after the mesh moves

    def assemble(self, snes: PETSc.SNES, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        """The Jacobian J (the operator)."""
        dolfinx.fem.petsc.assemble_jacobian(snes, x, J, None, **self.ctx)

    def precondition(self, J: PETSc.Mat, P: PETSc.Mat) -> None:
        """P = J + the added blocks (the preconditioner is then set up again)."""
        if self.stale:
            self.Q.zeroEntries()
            dolfinx.fem.petsc.assemble_matrix(self.Q, self.extra_form, self.bcs, diag=0.0)
            self.Q.assemble()
            self.stale = False
        J.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        P.axpy(1.0, self.Q, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)

    @staticmethod
    def _rigid_modes(
        Vv: dolfinx.fem.FunctionSpace, v_dofs: np.ndarray, W: dolfinx.fem.FunctionSpace, comm
    ) -> PETSc.NullSpace:
        """Translations and the rotation (-y, x), in the order of the v index set."""
        x = Vv.tabulate_dof_coordinates()
        owned = v_dofs < W.dofmap.index_map.size_local
        n = int(owned.sum())
        node = np.arange(len(v_dofs)) // 2
        comp = np.arange(len(v_dofs)) % 2
        node, comp = node[owned], comp[owned]
        xy = x[node, :2]
        modes = [np.where(comp == 0, 1.0, 0.0), np.where(comp == 1, 1.0, 0.0), np.where(comp == 0, -xy[:, 1], xy[:, 0])]
        vecs = []
        for m in modes:
            vec = PETSc.Vec().createMPI((n, PETSc.DECIDE), comm=comm)
            vec.setArray(m)
            vecs.append(vec)
        # orthonormalise (PETSc requires it for a NullSpace)
        basis: list[PETSc.Vec] = []
        for vec in vecs:
            for b in basis:
                vec.axpy(-vec.dot(b), b)
            vec.normalize()
            basis.append(vec)
        return PETSc.NullSpace().create(vectors=basis, comm=comm)

    def mesh_moved(self) -> None:
        """The mesh moved: reassemble the added blocks at the next Jacobian."""
        self.stale = True

    def attach(self, snes: PETSc.SNES) -> None:
        """Give the PC its index sets (after ``setFromOptions``, which made it a fieldsplit PC)."""
        pc = snes.getKSP().getPC()
        if pc.getType() == PETSc.PC.Type.FIELDSPLIT:
            pc.setFieldSplitIS(("v", self.is_v), ("s", self.is_s))
