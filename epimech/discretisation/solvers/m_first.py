"""The "M first" preconditioner of the (v, p, M) Jacobian: eliminate M with a lumped inverse, then Stokes.

Ordered as (M, v, p), the Jacobian of a step (force balance Eq. 17, incompressibility, kinematics
Eq. 2) is

    J = [[A_MM, A_Mv, 0], [A_vM, A_vv, J_vp], [0, J_pv, 0]],   J_pv = sigma J_vp^T (sigma = +-1).

In the Lagrangian frame the M equation has no spatial derivative of M: A_MM is (1 / dt) times a P1
mass matrix plus local terms, and its node-block lumping D (:func:`block_lumped_inverse`) is
spectrally equivalent to it uniformly in h. Eliminating M with D leaves a Stokes operator whose
velocity block carries the viscoelastic response of M over the step, A_vv - A_vM D^-1 A_Mv. The
model's viscous stress eta D'(v) makes A_vv itself non-elliptic (every v = (Re f, Im f), f
holomorphic, has D' = 0), so the pressure Schur complement is not close to a pressure mass matrix.
An augmented-Lagrangian transform fixes both: T = [[I, sigma gamma J_vp W], [0, I]] on the (v, p)
rows, W the inverse lumped pressure mass, gives T J with the same solution (T is invertible) and
the velocity block

    S_vv = A_vv - A_vM D^-1 A_Mv + gamma J_vp W J_vp^T   (elliptic),

whose pressure Schur complement is ~ -sigma (eta + gamma)^-1 W^-1 whatever the velocity block.
S_vv is assembled (sparse triple products, their symbolic part kept) at each set-up and gets one
V-cycle of smoothed-aggregation AMG (gamg; the wheel has no hypre or ML): heavy-edge-matching
aggregates (robust on the stretched cells of the Lagrangian mesh), two SOR sweeps per level, block
size 2 and the rigid-body near-nullspace at the current node positions; where the rigid-rotation tie
removed one velocity component of a node, on a padded numbering that has it back
(:class:`VelocityPadding`); with ``solver.strengthen_above`` its prolongation is smoothed twice
after a solve over that many Krylov iterations (:meth:`MFirstPC.strengthen`). A_MM^-1 is one SSOR
sweep. :meth:`MFirstPC.apply` is the block
factorisation of T J with these pieces. The inner solvers are KSPs under ``<prefix>m_first_M_``
and ``<prefix>m_first_v_``; ``<prefix>m_first_al_gamma`` (gamma / eta) and
``<prefix>m_first_factorisation`` (``full`` or ``lower``) are PETSc options too.

In the Eulerian frame A_MM also holds the SUPG-stabilised advection v . grad M: its node-block
lumping drops the advection (whose rows sum to ~0), which stays a good approximation while the
cell Courant number |v| dt / h is small, and SSOR on A_MM is a Gauss-Seidel sweep of the advection
(the Krylov counts of the Eulerian shear scene: docs/performance.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401

from petsc4py import PETSc

#: the options of the inner solvers, under the outer prefix
M_FIRST_INNER_OPTIONS: dict[str, Any] = {
    "m_first_M_ksp_type": "preonly",
    "m_first_M_pc_type": "sor",
    "m_first_v_ksp_type": "preonly",
    "m_first_v_pc_type": "gamg",
    "m_first_v_pc_gamg_type": "agg",
    "m_first_v_pc_gamg_mat_coarsen_type": "hem",
    "m_first_v_pc_gamg_threshold": 0.1,
    "m_first_v_pc_gamg_reuse_interpolation": True,
    "m_first_v_mg_levels_ksp_type": "richardson",
    "m_first_v_mg_levels_pc_type": "sor",
    "m_first_v_mg_levels_ksp_max_it": 2,
    "m_first_v_mg_levels_pc_sor_diagonal_shift": 1e-30,
}


#: gamg's prolongation smoothings of a strengthened M-first PC (:meth:`MFirstPC.strengthen`)
STRONG_SMOOTHS = 2


@dataclass
class VelocityPadding:
    """Node pairs for the velocity AMG when a tie removed one component of a node (the rigid-rotation
    tie): the AMG works on the padded numbering, both components of every node with a free
    component, where each removed component is a decoupled dummy (a diagonal entry, zero right-hand
    side, zero in the near-nullspace). So the AMG keeps block size 2 and the rigid-body modes.

    ``embed``: the padded global index of each reduced velocity unknown (this rank's, in order);
    ``dummies``: the padded global indices of the removed components, on all ranks (sorted);
    ``start``, ``local_size``: this rank's padded range; ``mask``: which of the W-local velocity dofs
    are padded unknowns, ``dummy_mask``: which of those are dummies; ``nullspace``: the rigid-body
    modes on the padded numbering (set, and reset when the mesh moves, by the owner)."""

    embed: PETSc.IS
    dummies: np.ndarray
    start: int
    local_size: int
    mask: np.ndarray
    dummy_mask: np.ndarray
    nullspace: PETSc.NullSpace | None = None

    def to_padded(self, cols: np.ndarray) -> np.ndarray:
        """Padded global indices of reduced global velocity indices (monotone)."""
        inserted_at = self.dummies - np.arange(len(self.dummies))
        return cols + np.searchsorted(inserted_at, cols, side="right")

    def pad(self, S: PETSc.Mat, out: PETSc.Mat | None = None) -> PETSc.Mat:
        """S (reduced velocity numbering) embedded in the padded one, with mean(diag S) on the dummies
        (into ``out``, a padding of an S of the same pattern, if given)."""
        indptr, cols, vals = S.getValuesCSR()
        diag = S.getDiagonal()
        dummy_value = diag.sum() / diag.getSize()
        diag.destroy()
        rows = self.embed.getIndices() - self.start
        lengths = np.ones(self.local_size, dtype=np.int64)
        lengths[rows] = np.diff(indptr)
        ptr = np.concatenate([[0], np.cumsum(lengths)]).astype(PETSc.IntType)
        new_cols = np.empty(ptr[-1], dtype=PETSc.IntType)
        new_vals = np.empty(ptr[-1])
        at = np.repeat(ptr[rows] - indptr[:-1], np.diff(indptr)) + np.arange(len(cols))
        new_cols[at] = self.to_padded(cols)
        new_vals[at] = vals
        dummies = np.setdiff1d(np.arange(self.local_size), rows)
        new_cols[ptr[dummies]] = self.start + dummies
        new_vals[ptr[dummies]] = dummy_value
        n = self.local_size
        if out is None:
            sizes = ((n, PETSc.DETERMINE), (n, PETSc.DETERMINE))
            out = PETSc.Mat().create(comm=S.getComm())
            out.setSizes(sizes, bsize=2)
            out.setType(PETSc.Mat.Type.AIJ)
            out.setPreallocationCSR((ptr, new_cols, new_vals))
        else:
            out.setValuesCSR(ptr, new_cols, new_vals)
        out.assemble()
        if self.nullspace is not None:
            out.setNearNullSpace(self.nullspace)
        return out


class MFirstPC:
    """A petsc4py Python PC context: the factorisation above.

    ``is_M``, ``is_v``, ``is_p``: index sets of M (node-major), v (node-major, block size 2, with
    the rigid-body modes composed as "nearnullspace") and p (None: compressible) in the system's
    numbering; ``lumped_Qp``: the row sums of the pressure mass matrix (a vector on ``is_p``);
    ``gamma``: the augmented-Lagrangian weight (a viscosity); ``viscosity``: eta."""

    def __init__(
        self,
        is_M: PETSc.IS,
        is_v: PETSc.IS,
        is_p: PETSc.IS | None,
        lumped_Qp: PETSc.Vec | None,
        prefix: str,
        *,
        viscosity: float,
        gamma: float,
        factorisation: str = "full",
        padding: VelocityPadding | None = None,
    ) -> None:
        self.is_M, self.is_v, self.is_p, self.prefix = is_M, is_v, is_p, prefix
        self.padding = padding
        #: build the AMG hierarchy afresh at the next set-up (the mesh moved); otherwise gamg keeps
        #: its interpolation and only recomputes the coarse operators
        self.new_hierarchy = True
        self.lumped_Qp, self.viscosity, self.gamma = lumped_Qp, viscosity, gamma
        self.factorisation = factorisation
        self.blocks: dict[str, PETSc.Mat] = {}
        self.products: dict[str, PETSc.Mat] = {}  # the set-up's sparse products, kept for the next
        self.S: PETSc.Mat | None = None
        self.ksp_M: PETSc.KSP | None = None
        self.ksp_v: PETSc.KSP | None = None
        self.sigma = 0.0  # J_pv = sigma J_vp^T (+1 or -1), found at the first set-up
        self.W: PETSc.Vec | None = None  # 1 / lumped Qp
        self.prolongation_smooths = 1  # gamg's smoothings of the prolongation; 2 once strengthened
        self.smooths_chosen = False  # the options set them (then they are kept)

    def _pairs(self) -> dict[str, tuple[PETSc.IS, PETSc.IS]]:
        out = {"MM": (self.is_M, self.is_M), "Mv": (self.is_M, self.is_v), "vM": (self.is_v, self.is_M)}
        out["vv"] = (self.is_v, self.is_v)
        if self.is_p is not None:
            out.update({"vp": (self.is_v, self.is_p), "pv": (self.is_p, self.is_v)})
        return out

    def _symmetry(self) -> float:
        """sigma with J_pv = sigma J_vp^T, from one random pair of vectors."""
        b = self.blocks
        xv, xp = b["pv"].createVecRight(), b["vp"].createVecRight()
        xv.setRandom()
        xp.setRandom()
        yp, yv = b["pv"].createVecLeft(), b["vp"].createVecLeft()
        b["pv"].mult(xv, yp)
        b["vp"].mult(xp, yv)
        ratio = xp.dot(yp) / yv.dot(xv)
        for vec in (xv, xp, yp, yv):
            vec.destroy()
        if not np.isclose(abs(ratio), 1.0, rtol=1e-6):
            raise RuntimeError(f"M-first PC: the pressure rows are not (+-) the transposed columns ({ratio})")
        return float(np.sign(ratio))

    def _velocity_block(self) -> PETSc.Mat:
        """S_vv = A_vv - A_vM D^-1 A_Mv + gamma B^T W B (B = -sigma J_pv, so that the last term is
        positive semi-definite: the augmented Lagrangian transform T J, see :meth:`apply`). The
        products keep their symbolic part, and S its pattern, from one set-up to the next (J's
        pattern is fixed): the sum is in place, and the AMG can reuse its interpolation."""
        b, work = self.blocks, self.products
        same = PETSc.Mat.Structure.SAME_NONZERO_PATTERN
        work["Dinv"] = block_lumped_inverse(b["MM"], out=work.get("Dinv"))
        work["C"] = work["Dinv"].matMult(b["Mv"], result=work.get("C"))
        work["E"] = b["vM"].matMult(work["C"], result=work.get("E"))  # A_vM D^-1 A_Mv
        terms = [(-1.0, work["E"]), (1.0, b["vv"])]
        if self.is_p is not None and self.gamma > 0:
            assert self.W is not None
            if "WB" not in work:
                work["WB"] = b["pv"].duplicate()
            b["pv"].copy(work["WB"], structure=same)
            work["WB"].diagonalScale(L=self.W)
            work["G"] = b["vp"].matMult(work["WB"], result=work.get("G"))  # sigma B^T W B
            terms.append((self.sigma * self.gamma, work["G"]))
        if "S" not in work:  # the pattern of the sum, once: A_vv's and G's are within that of E
            work["S"] = work["E"].duplicate()
            for _, term in terms[1:]:
                work["S"].axpy(1.0, term, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        S = work["S"]
        S.zeroEntries()
        for alpha, term in terms:
            S.axpy(alpha, term, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        return S

    def setUp(self, pc: PETSc.PC) -> None:
        _, P = pc.getOperators()
        db = PETSc.Options(self.prefix)
        self.gamma = db.getReal("m_first_al_gamma", self.gamma / self.viscosity) * self.viscosity
        self.factorisation = db.getString("m_first_factorisation", self.factorisation)
        self.smooths_chosen = db.hasName("m_first_v_pc_gamg_agg_nsmooths")
        for name, (rows, cols) in self._pairs().items():
            self.blocks[name] = P.createSubMatrix(rows, cols, submat=self.blocks.get(name))
        if self.is_p is not None:
            if not self.sigma:
                self.sigma = self._symmetry()
            assert self.lumped_Qp is not None
            self.W = self.lumped_Qp.copy()
            self.W.reciprocal()
        S = self._velocity_block()
        if self.padding is not None:
            S = self.padding.pad(S, out=self.S)
        else:
            if self.is_v.getBlockSize() == 2 and S.getBlockSize() != 2:
                S.setBlockSize(2)
            nullspace = self.is_v.query("nearnullspace")
            if nullspace is not None:
                S.setNearNullSpace(nullspace)
        self.S = S
        if self.ksp_M is None:
            self.ksp_M = self._inner(P.getComm(), "m_first_M_")
            self.ksp_v = self._inner(P.getComm(), "m_first_v_")
        assert self.ksp_v is not None
        if self.new_hierarchy:
            self.ksp_v.reset()
            self.new_hierarchy = False
        self.ksp_M.setOperators(self.blocks["MM"], self.blocks["MM"])
        self.ksp_v.setOperators(S, S)
        self.ksp_M.setUp()
        self.ksp_v.setUp()

    def strengthen(self) -> bool:
        """From the next set-up on, an AMG with its prolongation smoothed ``STRONG_SMOOTHS`` times:
        a stronger V-cycle with denser coarse operators and a dearer set-up (docs/performance.md
        measures both). True if it changed; False before the first set-up, if it already is
        strengthened, or if the options chose the smoothings or no gamg."""
        if self.ksp_v is None or self.smooths_chosen or self.prolongation_smooths >= STRONG_SMOOTHS:
            return False
        pc = self.ksp_v.getPC()
        if pc.getType() != PETSc.PC.Type.GAMG:
            return False
        pc.setGAMGSmooths(STRONG_SMOOTHS)
        self.prolongation_smooths = STRONG_SMOOTHS
        self.new_hierarchy = True
        return True

    def _inner(self, comm: PETSc.Comm, name: str) -> PETSc.KSP:
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(self.prefix + name)
        ksp.setFromOptions()
        return ksp

    def _work(self, x: PETSc.Vec) -> None:
        """Scatters from the system's vectors to each field's, and work vectors (once)."""
        fields = {"M": self.is_M, "v": self.is_v} | ({"p": self.is_p} if self.is_p is not None else {})
        self.scatters: dict[str, PETSc.Scatter] = {}
        self.vecs: dict[str, PETSc.Vec] = {}
        for name, iset in fields.items():
            sub = PETSc.Vec().createMPI((iset.getLocalSize(), PETSc.DETERMINE), comm=x.getComm())
            self.scatters[name] = PETSc.Scatter().create(x, iset, sub, None)
            for role in ("x", "y", "t"):
                self.vecs[role + name] = sub if role == "x" else sub.duplicate()
        if self.padding is not None:
            n = self.padding.local_size
            self.vecs["xpad"] = PETSc.Vec().createMPI((n, PETSc.DETERMINE), comm=x.getComm())
            self.vecs["ypad"] = self.vecs["xpad"].duplicate()
            self.pad_scatter = PETSc.Scatter().create(self.vecs["xv"], None, self.vecs["xpad"], self.padding.embed)

    def apply(self, pc: PETSc.PC, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """y = P^-1 x: (0) the augmented-Lagrangian transform x_v += sigma gamma J_vp W x_p (T J has
        the same solution as J; its Schur complement is ~ -sigma (eta + gamma) W^-1 whatever the
        velocity block), (1) y_M = A_MM^-1 x_M, (2) x_v -= A_vM y_M, (3) y_p = -sigma (eta + gamma)
        W x_p, y_v = S_vv^-1 (x_v - J_vp y_p), (4) ``full``: y_M = A_MM^-1 (x_M - A_Mv y_v)."""
        assert self.ksp_M is not None and self.ksp_v is not None
        if not hasattr(self, "scatters"):
            self._work(x)
        b, w, sc = self.blocks, self.vecs, self.scatters
        fwd, ins = PETSc.ScatterMode.FORWARD, PETSc.InsertMode.INSERT
        for name in sc:
            sc[name].scatter(x, w["x" + name], ins, fwd)
        xM, xv, yM, yv, tM, tv = w["xM"], w["xv"], w["yM"], w["yv"], w["tM"], w["tv"]
        if self.is_p is not None:
            assert self.W is not None
            xp, yp = w["xp"], w["yp"]
            yp.pointwiseMult(xp, self.W)
            b["vp"].mult(yp, tv)
            xv.axpy(self.gamma * self.sigma, tv)
            yp.scale(-self.sigma * (self.viscosity + self.gamma))
        self.ksp_M.solve(xM, yM)
        b["vM"].mult(yM, tv)
        xv.axpy(-1.0, tv)
        if self.is_p is not None:
            b["vp"].mult(yp, tv)
            xv.axpy(-1.0, tv)
        self._velocity_solve(xv, yv)
        if self.factorisation == "full":
            b["Mv"].mult(yv, tM)
            tM.aypx(-1.0, xM)
            self.ksp_M.solve(tM, yM)
        for name in sc:
            sc[name].scatter(w["y" + name], y, ins, PETSc.ScatterMode.REVERSE)

    def _velocity_solve(self, xv: PETSc.Vec, yv: PETSc.Vec) -> None:
        """yv = (AMG of S_vv) xv, through the padded numbering if there is one."""
        assert self.ksp_v is not None
        if self.padding is None:
            self.ksp_v.solve(xv, yv)
            return
        xpad, ypad = self.vecs["xpad"], self.vecs["ypad"]
        xpad.set(0.0)
        self.pad_scatter.scatter(xv, xpad, PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        self.ksp_v.solve(xpad, ypad)
        self.pad_scatter.scatter(ypad, yv, PETSc.InsertMode.INSERT, PETSc.ScatterMode.REVERSE)

    def destroy(self, pc: PETSc.PC) -> None:
        work = [*getattr(self, "scatters", {}).values(), *getattr(self, "vecs", {}).values()]
        work.append(getattr(self, "pad_scatter", None))
        padded = [self.S] if self.padding is not None else []
        for obj in [*self.blocks.values(), *self.products.values(), *padded, self.ksp_M, self.ksp_v, self.W, *work]:
            if obj is not None:
                obj.destroy()
        self.blocks, self.products = {}, {}


def block_lumped_inverse(A: PETSc.Mat, bs: int = 3, out: PETSc.Mat | None = None) -> PETSc.Mat:
    """The inverse of the node-block lumping of A (rows and columns node-major, ``bs`` components per
    node): D_(i a),(i b) = sum_j A_(i a),(j b). For a mass matrix (times a local 3 x 3 operator)
    this is the lumped mass, exact on smooth fields, where the plain diagonal is off by 2x (P1).
    ``out``: an earlier result for a matrix of the same layout, overwritten."""
    n = A.getLocalSize()[0]
    e, r = A.createVecs()
    sums = np.empty((n, bs))
    for b in range(bs):
        arr = np.zeros(n)
        arr[b::bs] = 1.0
        e.setArray(arr)
        A.mult(e, r)
        sums[:, b] = r.getArray(readonly=True)
    e.destroy()
    r.destroy()
    return block_diagonal(A, np.linalg.inv(sums.reshape(n // bs, bs, bs)), out=out)  # D_(i a),(i b)^-1


def block_diagonal(A: PETSc.Mat, blocks: np.ndarray, out: PETSc.Mat | None = None) -> PETSc.Mat:
    """The block-diagonal matrix with A's layout and the dense ``blocks`` (n_blocks, bs, bs) of the
    owned rows on its diagonal (block k on the rows and columns bs k ... bs k + bs - 1); into
    ``out`` (an earlier result of the same layout) if given."""
    nb, bs, _ = blocks.shape
    n = nb * bs
    start = A.getOwnershipRange()[0]
    indptr = np.arange(0, bs * n + 1, bs, dtype=PETSc.IntType)
    node_cols = start + bs * np.arange(nb)[:, None] + np.arange(bs)[None, :]
    indices = np.repeat(node_cols, bs, axis=0).ravel().astype(PETSc.IntType)
    values = blocks.reshape(n, bs).ravel()
    if out is None:
        out = PETSc.Mat().createAIJ(A.getSizes(), csr=(indptr, indices, values), comm=A.getComm())
    else:
        out.setValuesCSR(indptr, indices, values)
    out.assemble()
    return out
