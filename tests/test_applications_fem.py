"""2D finite-element runs of the uniform applications against the uniform path and the closed forms.

The exact solutions are uniform, which P2 velocity and P1 shape tensor represent exactly, so the
2D solution equals the uniform one to solver tolerance at every step (the pins, the rotation
tie and the periodic sides are consistent with it). Collective-safe: every rank runs, rank 0
reads the series and the values are broadcast before asserting.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from epimech.analysis import closed_forms as cf
from epimech.run.runner import run_loaded
from epimech.scene.schema import load_scene

from mpi4py import MPI

CE = "demos/scenes/contraction_elongation.toml"
SHEAR = "demos/scenes/shear_flow.toml"
STRETCH = "demos/scenes/stretch_relaxation.toml"
comm = MPI.COMM_WORLD


def shared(tmp_path: Path) -> Path:
    return Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None, root=0))


def run(path: str, overrides: list[str], out: Path) -> tuple[dict, dict]:
    scene = load_scene(path, overrides)
    run_loaded(scene, out, progress=False, comm=comm if scene.solver.kind == "fem" else MPI.COMM_SELF)
    comm.barrier()
    series = None
    if comm.rank == 0:
        with h5py.File(out / "series.h5") as f:
            series = {k: f[k][:] for k in f if isinstance(f[k], h5py.Dataset)}
        series["run"] = json.loads((out / "run.json").read_text())
    return scene, comm.bcast(series, root=0)


def compare(a: dict, b: dict, keys=("c", "M", "grad_v", "sigma")) -> float:
    """The largest difference of the series ``keys``, relative to each one's scale where it is above 1
    (the stress reaches ~10; Newton's tolerance is relative to the residual)."""
    assert len(a["t"]) == len(b["t"])
    return max(float(np.nanmax(np.abs(a[k] - b[k])) / max(1.0, np.nanmax(np.abs(a[k])))) for k in keys)


@pytest.mark.mpi
def test_ce_2d_equals_uniform_and_closed_form(tmp_path):
    d = shared(tmp_path)
    ov = ["geometry.nx=4", "geometry.ny=4", "time.dt=0.4", "time.t_end=40", "time.steady_tol=1e-7"]
    scene, fem = run(CE, ov, d / "fem")
    hom = run_hom_on_root(CE, ov + ["solver.kind=uniform"], d / "hom")
    assert compare(fem, hom) < 1e-9
    ref = cf.ce_steady(scene.model.as_table())
    assert abs(fem["c"][-1] - ref["c"]) < 1e-4
    assert abs(fem["grad_v"][-1][0, 0] - ref["dxvx"]) < 1e-4
    assert abs(fem["sigma"][-1]).max() < 1e-8  # traction-free everywhere
    assert fem["run"]["constraints"]["reduced_dofs"] == fem["run"]["dofs"] - 1  # one tied dof


@pytest.mark.mpi
@pytest.mark.parametrize(
    "geometry", [["geometry.nx=4", "geometry.ny=2"], ["geometry.shape=ellipse", "geometry.mesh_size=0.3"]]
)
def test_ce_rotation_tie_is_exact_on_a_non_square_domain(tmp_path, geometry):
    """A 2 x 1 box (structured) and a 2 x 1 ellipse (gmsh: no node in line with the centre) at an
    oblique signal: no rigid rotation, so the 2D run equals the uniform run (theta included). A tie
    v_y(3/4, 1/2) = v_x(1/2, 3/4) gave Omega = D_xy (Lx - Ly)/(Lx + Ly) here: theta off by 1.3e-2."""
    d = shared(tmp_path)
    ov = ["geometry.length=2", "geometry.height=1", *geometry, "signal.phi=0.7", "time.dt=0.4", "time.t_end=8"]
    _, fem = run(CE, ov, d / "fem")
    hom = run_hom_on_root(CE, ov + ["solver.kind=uniform"], d / "hom")
    assert abs(fem["grad_v"][-1][0, 1]) > 1e-2  # an oblique flow: D_xy != 0, so a rotation would show
    assert compare(fem, hom, ("c", "M", "grad_v", "sigma", "theta")) < 1e-8
    assert fem["run"]["constraints"]["reduced_dofs"] == fem["run"]["dofs"] - 1


def run_hom_on_root(path: str, overrides: list[str], d: Path) -> dict:
    hom = None
    if comm.rank == 0:
        _, hom = _run_serial(path, overrides, d)
    return comm.bcast(hom, root=0)


def _run_serial(path: str, overrides: list[str], out: Path) -> tuple[dict, dict]:
    scene = load_scene(path, overrides)
    run_loaded(scene, out, progress=False, comm=MPI.COMM_SELF)
    with h5py.File(out / "series.h5") as f:
        series = {k: f[k][:] for k in f if isinstance(f[k], h5py.Dataset)}
    return scene, series


@pytest.mark.mpi
def test_shear_2d_periodic_equals_uniform_and_closed_form(tmp_path):
    d = shared(tmp_path)
    ov = [
        "geometry.nx=4",
        "geometry.ny=4",
        "time.dt=0.5",
        "time.t_end=60",
        "time.steady_tol=1e-7",
        "loading.sigma_b=0.5",
    ]
    scene, fem = run(SHEAR, ov, d / "fem")
    hom = run_hom_on_root(SHEAR, ov + ["solver.kind=uniform"], d / "hom")
    assert compare(fem, hom) < 1e-9
    ref = cf.shear_passive_at(0.5, scene.model.as_table())
    gd = fem["grad_v"][-1][0, 1]
    assert abs(gd - ref["gamma_dot"]) < 1e-4 and abs(fem["c"][-1] - ref["c"]) < 1e-4
    assert abs(fem["theta"][-1] - ref["theta"]) < 1e-4
    assert abs(2 * 0.5 / gd - ref["eta_eff"]) < 1e-3
    assert fem["run"]["constraints"]["periodic"] == "x"


@pytest.mark.mpi
def test_eulerian_stretch_equals_lagrangian(tmp_path):
    """Fixed mesh with SUPG advection and the uniform inflow state vs the moving mesh (stretch and hold),
    and both against the uniform run of the same scene."""
    d = shared(tmp_path)
    ov = ["geometry.nx=4", "geometry.ny=4", "loading.ratio=1.2", "time.dt=0.05", "time.t_end=0.4"]
    _, lag = run(STRETCH, ov, d / "lag")
    _, eul = run(STRETCH, ov + ["discretisation.frame=eulerian"], d / "eul")
    hom = run_hom_on_root(STRETCH, ov + ["solver.kind=uniform"], d / "hom")
    assert lag["c"][-1] > 0.1
    assert compare(lag, eul, ("c", "M", "grad_v", "sigma", "Dr")) < 1e-9
    assert compare(lag, hom, ("c", "M", "grad_v", "sigma", "Dr")) < 1e-9
    assert eul["run"]["frame"] == "eulerian" and abs(eul["area"] - 1.0).max() < 1e-12


FREE = """
[geometry]
nx = 4
ny = 4
height = 1.5
[[boundary]]
name = "left"
type = "traction"
value = [{left}, 0.0]
[[boundary]]
name = "right"
type = "traction"
value = [{right}, 0.0]
[time]
t_end = 0.4
dt = 0.1
"""


def test_a_free_body_has_its_rigid_modes_pinned(tmp_path):
    """No velocity condition and no friction: the translations and the rotation are pinned (no zero
    pivot, no drift). Pulled by balanced tractions sigma_b on its ends, the free tissue carries the
    uniform stress sigma = sigma_b e_x e_x (force balance, whatever the constitutive law) and extends
    without rotating about its centre."""
    d = shared(tmp_path)
    if comm.rank == 0:
        (d / "free.toml").write_text(FREE.format(left=-0.1, right=0.1))
    comm.barrier()
    _, s = run(str(d / "free.toml"), [], d / "free")
    assert s["run"]["constraints"]["rigid_modes"].startswith("pinned")
    sigma, grad_v = s["sigma"][1:], s["grad_v"][1:]
    np.testing.assert_allclose(sigma[:, 0, 0], 0.1, rtol=1e-8)
    assert np.max(np.abs(sigma[:, [0, 1, 1], [1, 0, 1]])) < 1e-9
    assert np.max(np.abs(grad_v[:, 0, 1] - grad_v[:, 1, 0])) < 1e-12  # no rotation
    assert np.all(grad_v[:, 0, 0] > 1e-3)  # it does extend


def test_a_free_body_pulled_off_balance_is_refused(tmp_path):
    """Tractions summing to a force on a free body (no equilibrium): a SceneError naming the force."""
    from epimech.run.fem.simulation import Simulation
    from epimech.scene.keys import SceneError

    (tmp_path / "free.toml").write_text(FREE.format(left=0.0, right=0.1))
    with pytest.raises(SceneError, match=r"free body .* sum to a force F = \(0.15, 0\)"):
        Simulation(load_scene(tmp_path / "free.toml"), MPI.COMM_SELF)


ROLLERS = """
[geometry]
nx = 4
ny = 4
{boundaries}
[time]
t_end = 0.1
dt = 0.1
"""


def _rollers(*entries: tuple[str, str]) -> str:
    rows = [f'[[boundary]]\nname = "{name}"\ntype = "velocity"\nvalue = {value}' for name, value in entries]
    return ROLLERS.format(boundaries="\n".join(rows))


@pytest.mark.parametrize(
    "entries, free",
    [
        ((("left", '[0.0, "free"]'),), "translation along y"),
        ((("left", '[0.0, "free"]'), ("right", '[0.1, "free"]')), "translation along y"),
        ((("top", '["free", 0.0]'), ("bottom", '["free", 0.0]')), "translation along x"),
        ((("left", '[0.0, "free"]'), ("bottom", '["free", 0.0]')), None),  # rollers on two sides: held
    ],
)
def test_velocity_conditions_that_leave_a_rigid_motion_free_are_refused(tmp_path, entries, free):
    """Without friction, velocity conditions must hold both translations and the rotation; a rigid
    motion they leave free (a singular Jacobian) is a SceneError naming it."""
    from epimech.run.fem.simulation import Simulation
    from epimech.scene.keys import SceneError

    (tmp_path / "s.toml").write_text(_rollers(*entries))
    scene = load_scene(tmp_path / "s.toml")
    if free is None:
        Simulation(scene, MPI.COMM_SELF).close()
        return
    with pytest.raises(SceneError, match=f"leave a {free} of the tissue free"):
        Simulation(scene, MPI.COMM_SELF)
    Simulation(load_scene(tmp_path / "s.toml", ["model.xi=0.5"]), MPI.COMM_SELF).close()  # friction holds it
