"""PETSc options: each step problem has its own prefix, its options reach the solver pieces that
are set up during the first solve (MUMPS factor, the M-first PC's inner solvers), and PETSc's global
options database is left as it was."""

from __future__ import annotations

from runs import stretch_scene

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.solvers.petsc_options import ScopedOptions
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import load_scene

from petsc4py import PETSc


def scene(linear: str, **petsc_options):
    raw = stretch_scene(nx=3, dt=0.05, t_end=0.1)
    raw["model"] = {"incompressible": True}
    raw["solver"] = {"linear": linear, "petsc_options": petsc_options}
    return load_scene(raw=raw)


def test_two_runs_leave_the_options_database_unchanged_and_reach_the_solver(tmp_path):
    before = PETSc.Options().getAll()
    mumps = Simulation(scene("mumps", mat_mumps_icntl_14=150))
    mumps.run(tmp_path / "mumps", progress=False)
    fs = Simulation(scene("fieldsplit", m_first_M_pc_type="jacobi"))
    fs.run(tmp_path / "fieldsplit", progress=False)
    assert PETSc.Options().getAll() == before
    assert mumps.problem.solver.options.prefix != fs.problem.solver.options.prefix

    # MUMPS: LU by MUMPS, and the ICNTL given as a scene option (not the default 200) is in the factor
    pc = mumps.problem.solver.snes.getKSP().getPC()
    assert mumps.problem.solver.snes.getKSP().getType() == "preonly" and pc.getType() == "lu"
    assert pc.getFactorSolverType() == "mumps"
    assert pc.getFactorMatrix().getMumpsIcntl(14) == 150

    # fieldsplit: GMRES, the M-first PC; its inner solvers (created during the first solve) have the
    # default options (AMG on v) and the scene's (Jacobi on the M block, the default is SOR)
    ksp = fs.problem.solver.snes.getKSP()
    assert ksp.getType() == "gmres" and ksp.getPC().getType() == "python"
    inner = ksp.getPC().getPythonContext()
    assert inner.ksp_v.getPC().getType() == "gamg" and inner.ksp_v.getType() == "preonly"
    assert inner.ksp_M.getPC().getType() == "jacobi"


def test_scoped_options_restore_an_existing_entry():
    db = PETSc.Options()
    opts = ScopedOptions({"ksp_type": "cg", "ksp_monitor": None}, prefix="scoped_test_")
    db["scoped_test_ksp_type"] = "gmres"
    try:
        with opts.inserted():
            assert db.getString("scoped_test_ksp_type") == "cg" and db.hasName("scoped_test_ksp_monitor")
        assert db.getString("scoped_test_ksp_type") == "gmres" and not db.hasName("scoped_test_ksp_monitor")
    finally:
        db.delValue("scoped_test_ksp_type")
