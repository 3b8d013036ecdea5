"""Static condensation of a cell-wise M: each Newton system solved as a Stokes-sized (v, p) system.

With M discontinuous (``discretisation.M_family = "DG"``) in the Lagrangian frame, the M equation of
a step (kinematics Eq. 2, time-discretised; :mod:`epimech.discretisation.forms.shape_equation`) has no
spatial derivative and no facet term: every M row of the Jacobian couples only the dofs of one cell
(its M dofs and its v dofs; M_e = alpha q1 + (1 - alpha) q_n, L = grad v F_e^-1 and D_r(L, M_e),
Eq. 16, are pointwise, for every scheme and for the pulled-back evaluation configuration x_e). Hence,
ordered cell by cell, A_MM is block-diagonal with one dense (3 n_K) x (3 n_K) block per cell (n_K
the M dofs of a cell: 1 for DG0, 3 for DG1) and its inverse is exact and local. With u = (v, p),

    J = [[A_MM, A_Mu], [A_uM, A_uu]],   S = A_uu - A_uM A_MM^-1 A_Mu,

and the Newton step is  S y_u = x_u - A_uM A_MM^-1 x_M,  y_M = A_MM^-1 (x_M - A_Mu y_u): the same
step as the full system's (the elimination is exact), on a system of the size of a Taylor-Hood
Stokes problem whose velocity block keeps the P2 cell stencil (A_uM couples the v and M dofs of one
cell, so A_uM A_MM^-1 A_Mu couples v dofs of one cell only). The incompressibility rows have no M,
so only the velocity block of S differs from A_uu.

:class:`CondensedPC` is a petsc4py Python PC on the full J (outer KSP ``preonly``). S is solved by
the KSP under ``<prefix>condensed_``: MUMPS (``solver.linear = "condensed_mumps"``) or GMRES with
the Stokes part of the M-first preconditioner (:class:`~epimech.discretisation.solvers.m_first.MFirstPC`
with no M: the augmented Lagrangian, one gamg V-cycle with the rigid-body modes on the velocity
block, the lumped pressure mass; ``"condensed"``).
"""

from __future__ import annotations

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.forms.spaces import MixedSpace
from epimech.discretisation.solvers.linear_solvers import MFirstSplit
from epimech.discretisation.solvers.m_first import MFirstPC, block_diagonal

from petsc4py import PETSc


def cellwise_M_order(space: MixedSpace) -> tuple[np.ndarray, int]:
    """The W-local dofs of M on the owned cells, cell by cell (each cell's 3 n_K dofs contiguous),
    and the block size 3 n_K. Raises ValueError for a continuous M (its dofs are shared by cells)."""
    if not space.cellwise_M:
        raise ValueError(f"static condensation needs a cell-wise M (DG), not M in {space.M_family}{space.M_degree}")
    VM, to_W = space.collapse_with_dofs(space.iM)
    bs = VM.dofmap.index_map_bs
    n_cells = space.W.mesh.topology.index_map(space.W.mesh.topology.dim).size_local
    cells = VM.dofmap.list[:n_cells]
    unrolled = (bs * cells[:, :, None] + np.arange(bs)[None, None, :]).reshape(n_cells, -1)
    return to_W[unrolled].ravel(), unrolled.shape[1]


def cell_block_inverse(A: PETSc.Mat, bs: int) -> PETSc.Mat:
    """The exact inverse of a block-diagonal A (blocks of ``bs`` consecutive rows and columns), as
    a matrix with A's layout; ValueError if A has an entry outside its diagonal blocks."""
    indptr, cols, vals = A.getValuesCSR()
    n = A.getLocalSize()[0]
    diagonal = bs * (np.arange(n) // bs)[:, None] + np.arange(bs)[None, :]  # each row's block columns
    local = cols - A.getOwnershipRangeColumn()[0]
    if len(local) == n * bs and np.array_equal(local.reshape(n, bs), diagonal):  # the assembled pattern
        blocks = vals.reshape(n // bs, bs, bs)
    else:  # a pattern without some zeros of the blocks, or not block-diagonal
        rows = np.repeat(np.arange(n), np.diff(indptr))
        j = local - bs * (rows // bs)
        if np.any((j < 0) | (j >= bs)):
            raise ValueError("A_MM is not block-diagonal by cells: a term couples the M dofs of two cells")
        blocks = np.zeros((n // bs, bs, bs))
        blocks[rows // bs, rows % bs, j] = vals
    return block_diagonal(A, np.linalg.inv(blocks))


class CondensedPC:
    """A petsc4py Python PC context: the exact condensation above. ``split``: the index sets of v
    and p (block size 2 and rigid-body modes on v), the lumped pressure mass (:class:`MFirstSplit`);
    ``is_M``: M in the system's numbering, cell by cell, ``bs`` rows per cell; ``iterative``: S by
    GMRES with the M-first Stokes PC (else by the KSP's options alone: MUMPS)."""

    def __init__(self, split: MFirstSplit, is_M: PETSc.IS, bs: int, prefix: str, *, iterative: bool) -> None:
        self.split, self.is_M, self.bs, self.prefix, self.iterative = split, is_M, bs, prefix, iterative
        fields = [split.is_v] if split.is_p is None else [split.is_v, split.is_p]
        self.is_u = PETSc.IS().createGeneral(np.concatenate([f.getIndices() for f in fields]), comm=split.comm)
        self.blocks: dict[str, PETSc.Mat] = {}
        self.Ainv: PETSc.Mat | None = None
        self.C: PETSc.Mat | None = None  # A_MM^-1 A_Mu
        self.S: PETSc.Mat | None = None  # of the operator J
        self.S_P: PETSc.Mat | None = None  # the S the KSP on S builds its preconditioner from
        self.state = -1  # J's PETSc object state when S was made
        self.ksp: PETSc.KSP | None = None
        self.iterations = 0  # Krylov iterations on S since the last reset (``condensed``)
        self.last_iterations = 0  # of the last solve on S (the Krylov reuse policy reads it)

    def _stokes_pc(self) -> MFirstPC:
        """The M-first PC on S's numbering (v first, then p, on each rank), with no M."""
        sp, comm = self.split, self.split.comm
        start = self.S.getOwnershipRange()[0] if self.S is not None else 0
        nv = sp.is_v.getLocalSize()
        is_v = PETSc.IS().createStride(nv, first=start, step=1, comm=comm)
        if sp.is_v.getBlockSize() == 2:
            is_v.setBlockSize(2)
            is_v.compose("nearnullspace", sp.is_v.query("nearnullspace"))
        is_p = None
        if sp.is_p is not None:
            is_p = PETSc.IS().createStride(sp.is_p.getLocalSize(), first=start + nv, step=1, comm=comm)
        is_M = PETSc.IS().createGeneral(np.zeros(0, dtype=PETSc.IntType), comm=comm)
        return MFirstPC(
            is_M, is_v, is_p, sp.lumped_Qp, self.prefix + "condensed_", viscosity=sp.viscosity, gamma=sp.gamma
        )

    def _condense(self, P: PETSc.Mat) -> PETSc.Mat:
        """S = A_uu - A_uM A_MM^-1 A_Mu of an assembled J (keeps A_MM^-1 and A_MM^-1 A_Mu)."""
        pairs = {"MM": (self.is_M, self.is_M), "Mu": (self.is_M, self.is_u), "uM": (self.is_u, self.is_M)}
        pairs["uu"] = (self.is_u, self.is_u)
        for name, (rows, cols) in pairs.items():
            self.blocks[name] = P.createSubMatrix(rows, cols, submat=self.blocks.get(name))
        for old in (self.Ainv, self.C):
            if old is not None:
                old.destroy()
        self.Ainv = cell_block_inverse(self.blocks["MM"], self.bs)
        self.C = self.Ainv.matMult(self.blocks["Mu"])
        S = self.blocks["uM"].matMult(self.C)
        S.aypx(-1.0, self.blocks["uu"], structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        return S

    def setUp(self, pc: PETSc.PC) -> None:
        """Condense the operator J; S of this J is also the matrix the KSP on S builds its
        preconditioner (MUMPS factor, AMG) from, until the next set-up (a new P)."""
        A, _ = pc.getOperators()
        if self.split.stale:  # the lumped pressure mass of the current mesh
            self.split._lumped_pressure_mass()
            self.split.stale = False
        self._recondense(A)
        if self.S_P is not None:
            self.S_P.destroy()
        self.S_P = self.S
        if self.ksp is None:
            self.ksp = PETSc.KSP().create(A.getComm())
            self.ksp.setOptionsPrefix(self.prefix + "condensed_")
            if self.iterative:
                self.ksp.getPC().setType(PETSc.PC.Type.PYTHON)
                self.ksp.getPC().setPythonContext(self._stokes_pc())
            self.ksp.setFromOptions()
        self.ksp.setOperators(self.S, self.S_P)
        self.ksp.setUp()

    def _recondense(self, A: PETSc.Mat) -> None:
        """S, A_MM^-1 and A_MM^-1 A_Mu of the operator A (the previous S kept if it is S_P)."""
        S = self._condense(A)
        if self.S is not None and self.S is not self.S_P:
            self.S.destroy()
        self.S = S
        self.state = A.stateGet()

    def _operator_changed(self, pc: PETSc.PC) -> None:
        """The SNES assembled a new J but kept P (``condensed``: the Krylov reuse policy): the
        elimination follows J exactly (the same Newton step), the KSP on S keeps its preconditioner."""
        A, _ = pc.getOperators()
        if A.stateGet() == self.state:
            return
        assert self.ksp is not None
        self._recondense(A)
        self.ksp.setOperators(self.S, self.S_P)

    def _work(self, x: PETSc.Vec) -> None:
        """Scatters from the system's vectors to M's and u's, and work vectors (once)."""
        self.scatters: dict[str, PETSc.Scatter] = {}
        self.vecs: dict[str, PETSc.Vec] = {}
        for name, iset in (("M", self.is_M), ("u", self.is_u)):
            sub = PETSc.Vec().createMPI((iset.getLocalSize(), PETSc.DETERMINE), comm=x.getComm())
            self.scatters[name] = PETSc.Scatter().create(x, iset, sub, None)
            for role in ("x", "y", "t"):
                self.vecs[role + name] = sub if role == "x" else sub.duplicate()

    def apply(self, pc: PETSc.PC, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """y = J^-1 x by condensation: t_M = A_MM^-1 x_M, S y_u = x_u - A_uM t_M, y_M = t_M - C y_u."""
        self._operator_changed(pc)
        assert self.ksp is not None and self.Ainv is not None and self.C is not None
        if not hasattr(self, "scatters"):
            self._work(x)
        w, sc = self.vecs, self.scatters
        fwd, ins = PETSc.ScatterMode.FORWARD, PETSc.InsertMode.INSERT
        for name in sc:
            sc[name].scatter(x, w["x" + name], ins, fwd)
        self.Ainv.mult(w["xM"], w["tM"])
        self.blocks["uM"].mult(w["tM"], w["tu"])
        w["xu"].axpy(-1.0, w["tu"])
        self.ksp.solve(w["xu"], w["yu"])
        self.last_iterations = self.ksp.getIterationNumber()
        self.iterations += self.last_iterations
        if self.ksp.getConvergedReason() < 0:
            pc.setFailedReason(PETSc.PC.FailedReason.SUBPC_ERROR)
        self.C.mult(w["yu"], w["yM"])
        w["yM"].aypx(-1.0, w["tM"])
        for name in sc:
            sc[name].scatter(w["y" + name], y, ins, PETSc.ScatterMode.REVERSE)

    def destroy(self, pc: PETSc.PC) -> None:
        work = [*getattr(self, "scatters", {}).values(), *getattr(self, "vecs", {}).values()]
        S = [self.S] if self.S is not self.S_P else []
        for obj in [*self.blocks.values(), self.Ainv, self.C, *S, self.S_P, self.ksp, self.is_u, *work]:
            if obj is not None:
                obj.destroy()
        self.blocks = {}


def attach_condensed(snes: PETSc.SNES, split: MFirstSplit, *, iterative: bool) -> CondensedPC:
    """Make the SNES's PC the condensation (the M index set cell by cell, in the system's numbering)."""
    local, bs = cellwise_M_order(split.space)
    keep, is_M = split._index_set(local)
    if not keep.all():
        raise ValueError("a tie or constraint acts on M dofs: the condensation needs every M dof free")
    ctx = CondensedPC(split, is_M, bs, snes.getOptionsPrefix(), iterative=iterative)
    pc = snes.getKSP().getPC()
    pc.setType(PETSc.PC.Type.PYTHON)
    pc.setPythonContext(ctx)
    return ctx
