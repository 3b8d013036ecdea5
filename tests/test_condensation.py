"""A cell-wise (DG) M and its static condensation: the condensed solves give the Newton iterates of
MUMPS on the full system of the same discretisation, for every scheme; the iterative condensed solve
keeps its Krylov count within the bound on two mesh sizes; the uniform stretch still matches Eq. 18;
the DG1 M converges at h^2 (manufactured solution); the condensed solves agree on 2 ranks (mpi);
a DG run restarts to the uninterrupted result;
a DG M outside the Lagrangian frame and a condensed solver without it are refused at load."""

from __future__ import annotations

import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from runs import read_series, run_raw, stretch_scene
from test_solvers import KRYLOV_BOUND

from epimech import _dolfinx  # noqa: F401
from epimech.analysis.closed_forms import stretch_c
from epimech.physics.parameters import DEFAULTS
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import SceneError, load_scene

ROOT = Path(__file__).resolve().parents[1]
DG1 = ("discretisation.M_family='DG'", "discretisation.M_degree=1")


def run(tmp_path: Path, linear: str, nx: int, *overrides: str) -> tuple[np.ndarray, dict]:
    """The final state and run.json info of a short stretch run with a DG1 M, exact Newton."""
    sc = load_scene(
        ROOT / "demos/scenes/stretch_relaxation.toml",
        [f"geometry.nx={nx}", f"geometry.ny={nx}", f"solver.linear='{linear}'", "output.interval=0"]
        + ["solver.reuse_jacobian=false", *DG1, *overrides],
    )
    with Simulation(sc) as sim:
        summary = sim.run(tmp_path / f"{linear}-{nx}-{len(overrides)}", progress=False, quiet=True, force=True)
        state = sim.problem.w.x.array.copy()
    return state, summary.info


@pytest.mark.parametrize("scheme", ["midpoint", "bdf2", "backward_euler"])
def test_condensed_mumps_gives_the_full_systems_newton_iterates(tmp_path, scheme):
    """The elimination is exact (A_MM block-diagonal by cells for every scheme, or the condensation
    raises): the same Newton iterates, to round-off, and the same Newton iteration count."""
    over = (f"time.scheme='{scheme}'", "time.t_end=0.06")
    full, info_full = run(tmp_path, "mumps", 6, *over)
    condensed, info = run(tmp_path, "condensed_mumps", 6, *over)
    assert np.max(np.abs(condensed - full)) <= 1e-10 * np.max(np.abs(full))
    assert info["newton_iterations"] == info_full["newton_iterations"]
    assert info["solver_metrics"]["linear"] == "condensed_mumps"


def test_condensed_krylov_count_is_bounded_flat_in_h_and_the_solution_is_mumps(tmp_path):
    per_newton = []
    for nx in (8, 16):
        direct, _ = run(tmp_path, "mumps", nx, "time.t_end=0.06")
        iterative, info = run(tmp_path, "condensed", nx, "time.t_end=0.06")
        # the same Newton iterates to the Newton tolerance (snes_rtol 1e-10 on the residual)
        assert np.max(np.abs(iterative - direct)) <= 1e-7 * np.max(np.abs(direct)), nx
        per_newton.append(info["solver_metrics"]["linear_iterations_per_newton"])
    assert max(per_newton) <= KRYLOV_BOUND, per_newton
    assert per_newton[1] <= 1.15 * per_newton[0], per_newton  # does not grow with h
    # the Krylov reuse policy (J fresh at each Newton iteration, the AMG kept): exact Newton steps,
    # the condensation follows J (the Newton iteration count of MUMPS without reuse)
    kept, info_kept = run(tmp_path, "condensed", 8, "time.t_end=0.06", "solver.reuse_jacobian=true")
    direct, info_direct = run(tmp_path, "mumps", 8, "time.t_end=0.06")
    assert np.max(np.abs(kept - direct)) <= 1e-7 * np.max(np.abs(direct))
    assert info_kept["newton_iterations"] == info_direct["newton_iterations"]
    assert info_kept["solver_metrics"]["calls"]["setup"] < info_kept["newton_iterations"]


@pytest.mark.mpi
def test_condensed_solves_agree_with_mumps_on_any_rank_count(shared_tmp):
    """The index sets of the condensation (M cell by cell, u = v then p on each rank) and S's
    numbering hold on several ranks: the owned dofs of both condensed solves equal MUMPS's."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD

    def owned(linear: str) -> tuple[np.ndarray, int]:
        sc = load_scene(
            ROOT / "demos/scenes/stretch_relaxation.toml",
            ["geometry.nx=8", "geometry.ny=8", f"solver.linear='{linear}'", "output.interval=0"]
            + ["time.t_end=0.06", "solver.reuse_jacobian=false", *DG1],
        )
        with Simulation(sc) as sim:
            info = sim.run(shared_tmp / linear, progress=False, quiet=True, force=True).info
            W = sim.problem.space.W
            n_owned = W.dofmap.index_map.size_local * W.dofmap.index_map_bs
            return sim.problem.w.x.array[:n_owned].copy(), info["newton_iterations"]

    direct, its = owned("mumps")
    scale = comm.allreduce(float(np.max(np.abs(direct))), op=MPI.MAX)
    for linear, tol in (("condensed_mumps", 1e-10), ("condensed", 1e-7)):
        x, its_x = owned(linear)
        assert comm.allreduce(float(np.max(np.abs(x - direct))), op=MPI.MAX) <= tol * scale, linear
        assert its_x == its, linear


@pytest.mark.parametrize("degree", [0, 1])
def test_stretch_with_a_dg_M_matches_the_reduced_equation(tmp_path, degree):
    """As tests/test_stretch.py, with M in DG0 / DG1 and the condensed MUMPS solve: c(t) within 1e-3
    of Eq. 18 over stretch (a = 5) and relaxation, det M constant, area conserved."""
    raw = stretch_scene(nx=4, dt=0.02, t_end=4.0)
    raw["discretisation"] = {"M_family": "DG", "M_degree": degree}
    raw["solver"] = {"linear": "condensed_mumps"}
    run_raw(raw, tmp_path / "stretch")
    s = read_series(tmp_path / "stretch")
    ref = stretch_c(s["t"], DEFAULTS, rate=1.0, ratio=5.0)
    assert s["t"][-1] == pytest.approx(4.0)
    assert np.max(np.abs(s["c"] - ref)) < 1e-3
    assert ref.max() > 1.2
    M0 = DEFAULTS["M0"]
    assert np.all(np.abs(s["det_M_min"] / M0**2 - 1) < 1e-9)
    assert np.all(np.abs(s["det_M_max"] / M0**2 - 1) < 1e-9)
    assert np.allclose(s["area"], 1.0, rtol=1e-9)


def test_dg1_M_converges_at_second_order():
    """The manufactured vortex (tests/test_manufactured.py's case) with M in DG1 and the condensed
    solve: v ~ h^3, p ~ h^2 as with a continuous M, and M ~ h^2."""
    from epimech.analysis import manufactured as mms

    errs = [
        mms.run(nx, 0.025, 0.1, "midpoint", M_degree=1, M_family="DG", linear="condensed_mumps").errors
        for nx in (4, 8, 16)
    ]
    rate = {f: [math.log2(a[f] / b[f]) for a, b in pairwise(errs)] for f in ("v", "p", "M")}
    assert min(rate["v"]) > 2.8 and min(rate["p"]) > 2.0, rate
    assert min(rate["M"]) > 1.9 and rate["M"][-1] < 2.2, rate
    assert errs[-1]["v"] < 1e-4 and errs[-1]["M"] < 5e-4


def test_dg_run_restarts_to_the_uninterrupted_result(tmp_path):
    """The checkpoint of a DG M (cell-wise rows) restores the state: the extended run equals the
    uninterrupted one to 1e-12."""
    from epimech.run.runner import restart_run

    raw = stretch_scene(nx=2, dt=0.05, t_end=0.2, scheme="bdf2")
    raw["discretisation"] = {"M_family": "DG", "M_degree": 1}
    raw["solver"] = {"linear": "condensed_mumps", "reuse_jacobian": False}
    run_raw(raw, tmp_path / "a")
    restart_run(tmp_path / "a", ["time.t_end=0.4"], progress=False)
    run_raw({**raw, "time": {**raw["time"], "t_end": 0.4}}, tmp_path / "ref")
    a, b = read_series(tmp_path / "a"), read_series(tmp_path / "ref")
    assert a["t"].shape == b["t"].shape
    for k in ("c", "M", "sigma", "area"):
        scale = max(1.0, float(np.nanmax(np.abs(b[k]))))  # rates are NaN at t = 0
        assert np.allclose(a[k], b[k], rtol=0, atol=1e-12 * scale, equal_nan=True), k


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (("discretisation.M_family='DG'", "discretisation.frame='eulerian'"), r"M_family = 'DG' with frame"),
        (("solver.linear='condensed'",), r"solver.linear = 'condensed' needs discretisation.M_family = 'DG'"),
        (("discretisation.M_degree=0",), r"M_degree = 0 needs M_family = 'DG'"),
    ],
)
def test_cellwise_M_choices_are_checked_at_load(overrides, message):
    with pytest.raises(SceneError, match=message):
        load_scene(ROOT / "demos/scenes/stretch_relaxation.toml", list(overrides))


def test_cell_block_inverse_is_exact_and_refuses_a_coupling_of_two_cells():
    """The inverse of random well-conditioned blocks, whether the CSR pattern holds every block entry
    or not; an entry between two blocks is a named error."""
    from epimech.discretisation.solvers.condensation import cell_block_inverse

    from petsc4py import PETSc

    rng = np.random.default_rng(1)
    nb, bs = 5, 3
    blocks = rng.random((nb, bs, bs)) + 3 * np.eye(bs)
    dense = np.zeros((nb * bs, nb * bs))
    for k in range(nb):
        dense[k * bs : (k + 1) * bs, k * bs : (k + 1) * bs] = blocks[k]
    dense[0, 1] = 0.0  # a zero the pattern leaves out (the general path)
    for with_coupling in (False, True):
        A = PETSc.Mat().createDense(dense.shape, array=dense.copy(), comm=PETSc.COMM_SELF)
        A.assemble()
        A = A.convert("aij")
        if with_coupling:
            A.setOption(PETSc.Mat.Option.NEW_NONZERO_ALLOCATION_ERR, False)
            A.setValue(0, bs, 1.0)
            A.assemble()
            with pytest.raises(ValueError, match="couples the M dofs of two cells"):
                cell_block_inverse(A, bs)
            continue
        inv = cell_block_inverse(A, bs)
        assert np.allclose(inv.convert("dense").getDenseArray() @ dense, np.eye(nb * bs), atol=1e-12)
