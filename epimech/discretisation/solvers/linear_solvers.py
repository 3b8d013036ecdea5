"""The linear solver of each Newton iteration: MUMPS, or GMRES with the M-first preconditioner.

``solver.linear = "mumps"``: LU of the Jacobian by MUMPS (``MUMPS_OPTIONS``).

``solver.linear = "fieldsplit"``: the iterative solver (``FIELDSPLIT_OPTIONS``), right-preconditioned
GMRES on the Jacobian J of (v, p, M) with the block preconditioner of
:mod:`epimech.discretisation.solvers.m_first`: M is eliminated first with a node-block lumped inverse of its
block (in the Lagrangian frame a mass matrix plus local terms), an augmented-Lagrangian transform
(exact: the same Newton step) makes the pressure Schur complement ~ the lumped pressure mass matrix
/ (eta + gamma), and the velocity block of the reduced (v, p) system, A_vv - A_vM D^-1 A_Mv + gamma
B^T W B, gets one V-cycle of smoothed-aggregation AMG (gamg, heavy-edge matching; the wheel has no
hypre) with the rigid-body near-nullspace. With ``solver.strengthen_above = N`` (0: never) the AMG's
prolongation is smoothed twice after the first linear solve of more than N Krylov iterations, for
the rest of the run (:meth:`MFirstPC.strengthen`). Only the preconditioner differs from Newton with
LU: the converged solutions agree to the Newton tolerance. Its Krylov counts, time and memory
against MUMPS are measured by ``benchmarks/solver_scaling.py`` and
``benchmarks/solver_robustness.py`` (docs/performance.md).

``solver.linear = "auto"`` (the default) is resolved by :func:`choose_linear`: MUMPS at every size
and rank count. PETSc options under the problem's prefix override the defaults here.

``solver.linear = "condensed_mumps"`` / ``"condensed"`` (a cell-wise, DG, M only): M eliminated
exactly cell by cell (:mod:`epimech.discretisation.solvers.condensation`), the Stokes-sized (v, p) system
solved by MUMPS / by GMRES with the Stokes part of the M-first preconditioner.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.constraints import ReducedSystem
from epimech.discretisation.forms.spaces import MixedSpace
from epimech.discretisation.solvers.m_first import M_FIRST_INNER_OPTIONS, MFirstPC, VelocityPadding
from epimech.scene.choices import LINEAR_SOLVERS

import dolfinx
import dolfinx.fem.petsc
import ufl
from mpi4py import MPI
from petsc4py import PETSc

log = logging.getLogger(__name__)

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
    **M_FIRST_INNER_OPTIONS,
}

#: outer KSP (one application of the PC: the exact condensation) and the MUMPS solve of S
CONDENSED_MUMPS_OPTIONS: dict[str, Any] = {
    "ksp_type": "preonly",
    "condensed_ksp_type": "preonly",
    "condensed_pc_type": "lu",
    "condensed_pc_factor_mat_solver_type": "mumps",
    "condensed_mat_mumps_icntl_14": 200,
}

#: outer KSP as above; S by right-preconditioned GMRES with the M-first PC's Stokes part
CONDENSED_OPTIONS: dict[str, Any] = {
    "ksp_type": "preonly",
    "condensed_ksp_type": "gmres",
    "condensed_ksp_pc_side": "right",
    "condensed_ksp_rtol": 1e-8,
    "condensed_ksp_atol": 1e-14,
    "condensed_ksp_max_it": 500,
    "condensed_ksp_gmres_restart": 200,
    **{"condensed_" + k: v for k, v in M_FIRST_INNER_OPTIONS.items()},
}


#: the augmented-Lagrangian weight gamma of the M-first PC, in units of eta (PETSc option
#: ``m_first_al_gamma``; the counts for other values are in docs/performance.md)
AL_GAMMA = 2.0

#: ``auto``: the reason :func:`choose_linear` gives for MUMPS, written to run.json's
#: ``solver_metrics.linear_reason`` (the measurements: docs/performance.md, "solver.linear = auto")
AUTO_EVIDENCE = (
    "MUMPS was 5-12x faster per step than the iterative solver at every size and rank count measured "
    "(1e3 to 9.6e5 dofs, 1 and 2 ranks), which needed 1.5-2.1x MUMPS's memory from 5e4 dofs on; "
    "no crossover in sight (docs/performance.md)"
)


def choose_linear(requested: str, dofs: int, ranks: int) -> tuple[str, str]:
    """The linear solver for ``solver.linear = requested`` and the reason run.json records. A
    named solver is returned as it is; ``auto`` is MUMPS whatever ``dofs`` and ``ranks``, with
    ``AUTO_EVIDENCE`` as the reason."""
    if requested != "auto":
        return requested, "solver.linear"
    return "mumps", f"auto: {dofs} dofs on {ranks} rank(s): {AUTO_EVIDENCE}"


def default_options(linear: str) -> dict[str, Any]:
    if linear == "mumps":
        return dict(MUMPS_OPTIONS)
    if linear == "fieldsplit":
        return dict(FIELDSPLIT_OPTIONS)
    if linear == "condensed_mumps":
        return dict(CONDENSED_MUMPS_OPTIONS)
    if linear == "condensed":
        return dict(CONDENSED_OPTIONS)
    raise ValueError(f"solver.linear = {linear!r}: expected one of {LINEAR_SOLVERS}")


class MFirstSplit:
    """The index sets, lumped pressure mass and preconditioning matrix (a copy of J, kept while the
    reuse policy keeps it) of the M-first PC (:mod:`epimech.discretisation.solvers.m_first`).

    ``reduced``: the system is the reduced one of tied dofs, P^T J P (periodic sides): the index sets
    number the reduced unknowns (the free dofs), the lumped pressure mass is P^T of the full one."""

    def __init__(
        self,
        space: MixedSpace,
        viscosity: float,
        gamma: float,
        reduced: ReducedSystem | None = None,
    ) -> None:
        W = space.W
        self.comm = comm = W.mesh.comm
        self.space, self.viscosity, self.gamma, self.reduced = space, viscosity, gamma, reduced
        Vv, v_dofs = space.collapse_with_dofs(space.iv)
        _, M_dofs = space.collapse_with_dofs(space.iM)
        keep_v, self.is_v = self._index_set(v_dofs)
        # node pairs (x, y) for the AMG; where a tie removed one component of a node (the rigid-rotation
        # tie) the AMG works on a padded numbering that has it back (m_first.VelocityPadding)
        self._velocity = (Vv, keep_v, np.arange(len(v_dofs)) % 2)
        self.padding: VelocityPadding | None = None
        if comm.allreduce(self.is_v.getLocalSize() % 2 == 0, op=MPI.LAND):
            self.is_v.setBlockSize(2)
        else:
            self.padding = velocity_padding(keep_v, v_dofs < W.dofmap.index_map.size_local, comm)
        self.is_M = self._index_set(M_dofs)[1]
        self.is_p: PETSc.IS | None = None
        self.lumped_Qp: PETSc.Vec | None = None
        if space.ip is not None:
            _, p_dofs = space.collapse_with_dofs(space.ip)
            self.is_p = self._index_set(p_dofs)[1]
            q = space.split(ufl.TestFunction(W))[1]
            self.mass_form = dolfinx.fem.form(q * ufl.dx)
        self.P: PETSc.Mat | None = None
        self.context: MFirstPC | None = None
        self._rigid_body_modes()  # also read by the condensed route's Stokes PC (at its construction)
        self.stale = True

    def _index_set(self, local: np.ndarray) -> tuple[np.ndarray, PETSc.IS]:
        """Which of the W-local dofs ``local`` are unknowns of the system (owned, and free if reduced),
        and their index set, in the order of ``local``."""
        im = self.space.W.dofmap.index_map
        keep = local < im.size_local
        if self.reduced is None:
            glob = im.local_to_global(local[keep].astype(np.int32))
        else:
            red = self.reduced
            keep &= red.free[np.minimum(local, red.n_own - 1)]
            index = red.P.getOwnershipRangeColumn()[0] + np.cumsum(red.free) - 1
            glob = index[local[keep]]
        return keep, PETSc.IS().createGeneral(np.asarray(glob, dtype=PETSc.IntType), comm=self.comm)

    def preconditioning_matrix(self, J: PETSc.Mat) -> PETSc.Mat:
        """The matrix P (J's pattern; the SNES's preconditioning matrix), made once from an assembled J."""
        if self.P is None:
            self.P = J.duplicate(copy=True)
        return self.P

    def _lumped_pressure_mass(self) -> None:
        """Row sums of the pressure mass matrix on the current mesh (a vector on is_p)."""
        if self.is_p is None:
            return
        b = dolfinx.fem.petsc.assemble_vector(self.mass_form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self.reduced is not None:
            br = self.reduced.P.createVecRight()
            self.reduced.P.multTranspose(b, br)
            b.destroy()
            b = br
        sub = b.getSubVector(self.is_p)
        if self.lumped_Qp is None:
            self.lumped_Qp = sub.copy()
        else:
            sub.copy(self.lumped_Qp)
        b.restoreSubVector(self.is_p, sub)
        b.destroy()

    def _rigid_body_modes(self) -> None:
        """The velocity AMG's near-nullspace at the current node positions (the Lagrangian mesh moves:
        a rotation about the reference positions is no rigid motion of the stretched tissue)."""
        Vv, keep, comp = self._velocity
        x = Vv.tabulate_dof_coordinates()[np.arange(len(keep)) // 2, :2]
        if self.padding is None:
            self.is_v.compose("nearnullspace", rigid_modes(x[keep], comp[keep], self.comm))
        else:
            pad = self.padding
            pad.nullspace = rigid_modes(x[pad.mask], comp[pad.mask], self.comm, zero=pad.dummy_mask)

    def _refresh(self) -> None:
        """What depends on the mesh: the lumped pressure mass, the rigid-body modes and the AMG
        hierarchy (built afresh at the next set-up; kept, with its interpolation, while the mesh stays)."""
        if self.stale:
            self._lumped_pressure_mass()
            self._rigid_body_modes()
            if self.context is not None:
                self.context.new_hierarchy = True
            self.stale = False

    def precondition(self, J: PETSc.Mat, P: PETSc.Mat) -> None:
        """P = J (the PC's set-up then builds its blocks)."""
        self._refresh()
        J.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)

    def mesh_moved(self) -> None:
        self.stale = True

    def strengthen(self) -> bool:
        """A stronger velocity AMG from the next set-up on (:meth:`MFirstPC.strengthen`), logged;
        False where there is none to make (not the M-first PC, or already strong)."""
        if self.context is None or not self.context.strengthen():
            return False
        if self.comm.rank == 0:
            log.info(
                "M-first PC: a linear solve over solver.strengthen_above Krylov iterations; the velocity "
                "AMG now smooths its prolongation %d times (docs/performance.md)",
                self.context.prolongation_smooths,
            )
        return True

    def attach(self, snes: PETSc.SNES) -> None:
        """Make the SNES's PC the M-first PC."""
        self._refresh()
        pc = snes.getKSP().getPC()
        pc.setType(PETSc.PC.Type.PYTHON)
        self.context = MFirstPC(
            self.is_M,
            self.is_v,
            self.is_p,
            self.lumped_Qp,
            snes.getOptionsPrefix(),
            viscosity=self.viscosity,
            gamma=self.gamma,
            padding=self.padding,
        )
        pc.setPythonContext(self.context)


def velocity_padding(keep: np.ndarray, owned: np.ndarray, comm: MPI.Comm) -> VelocityPadding:
    """The padded velocity numbering (m_first.VelocityPadding) of the W-local velocity dofs (node-major
    pairs) that are ``owned``, of which ``keep`` are reduced unknowns: both components of every node
    with one kept (its rigid-body modes are set by the caller, zero on the dummies)."""
    node_kept = (keep[0::2] | keep[1::2]) & owned[0::2]
    mask = np.repeat(node_kept, 2)
    n = int(mask.sum())
    start = comm.exscan(n) or 0
    dummy = ~keep[mask]
    dummies = np.concatenate(comm.allgather(start + np.flatnonzero(dummy))).astype(np.int64)
    embed = PETSc.IS().createGeneral(np.asarray(start + np.flatnonzero(~dummy), dtype=PETSc.IntType), comm=comm)
    return VelocityPadding(embed, np.sort(dummies), start, n, mask, dummy)


def rigid_modes(x: np.ndarray, comp: np.ndarray, comm: MPI.Comm, zero: np.ndarray | None = None) -> PETSc.NullSpace:
    """Translations and the rotation (-y, x) of velocity dofs at points ``x`` (n, 2) with components
    ``comp`` (0: x, 1: y), set to 0 where ``zero``, orthonormalised (as PETSc's NullSpace requires)."""
    keep = np.ones(len(comp)) if zero is None else np.where(zero, 0.0, 1.0)
    modes = [np.where(comp == 0, 1.0, 0.0), np.where(comp == 1, 1.0, 0.0), np.where(comp == 0, -x[:, 1], x[:, 0])]
    modes = [keep * m for m in modes]
    basis: list[PETSc.Vec] = []
    for m in modes:
        vec = PETSc.Vec().createMPI((len(m), PETSc.DECIDE), comm=comm)
        vec.setArray(m)
        for b in basis:
            vec.axpy(-vec.dot(b), b)
        vec.normalize()
        basis.append(vec)
    return PETSc.NullSpace().create(vectors=basis, comm=comm)
