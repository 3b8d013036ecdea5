"""Spatially varying inputs: region tables, expressions, friction, initial M from a file."""

from __future__ import annotations

import math
from dataclasses import replace

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from epimech.discretisation.initial_data import (
    InitialShapeError,
    gather_shape_samples,
    read_shape_samples,
    write_shape_samples,
)
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import SceneError, load_scene
from geometry import GeometryError

import dolfinx_solver  # noqa: F401

import dolfinx
from mpi4py import MPI

COMM = MPI.COMM_WORLD
M0 = 1.0 / math.pi
#: paper Fig. 3 units: Gamma(0) = gamma0 / (2 sqrt M0) + 2 pi kappa0 = 0.1 + 0.4
PASSIVE = {"M0": M0, "gamma0": 0.2 * math.sqrt(M0), "kappa0": 0.4 / (2 * math.pi), "eta1": 1.0, "nu1": 0.1, "eta": 5.0}
WING = {
    "shape": "wing",
    "length": 2.0,
    "height": 1.0,
    "hinge_length": 0.6,
    "hinge_width": 0.5,
    "tip_length": 0.5,
    "mesh_size": 0.2,
}


def relax_ode(c0: float, t: np.ndarray, eta1: float) -> np.ndarray:
    """Held uniform tissue (v = 0): dc/dt = -2 Gamma(c) sinh(c) / eta1, with
    Gamma(c) = gamma0 / (2 sqrt(M0 cosh c)) + 2 pi kappa0 (from Eqs. 2, 8, 16: D_r = sigma_e'/eta1)."""
    p = PASSIVE

    def rhs(_t, c):
        g = p["gamma0"] / (2 * np.sqrt(p["M0"] * np.cosh(c))) + 2 * np.pi * p["kappa0"]
        return -2 * g * np.sinh(c) / eta1

    return solve_ivp(rhs, (0, t[-1]), [c0], t_eval=t, rtol=1e-11, atol=1e-13).y[0]


def _run(tmp_path, name: str, raw: dict):
    sim = Simulation(load_scene(raw=raw), COMM)
    out = COMM.bcast(str(tmp_path / name) if COMM.rank == 0 else None)
    from pathlib import Path

    sim.run(Path(out), progress=False)
    return sim, Path(out)


def _series(out, *keys):
    data = None
    if COMM.rank == 0:
        with h5py.File(out / "series.h5") as f:
            data = {k: f[k][:] for k in keys}
    return COMM.bcast(data)


def _uniform_shape_file(path, c0: float, theta: float = 0.0, extent=((-2, -2), (4, 2))) -> None:
    """Shape samples of a uniform M = M0 exp(c0 Theta(theta)) at the corners of a box."""
    M = M0 * (
        math.cosh(c0) * np.eye(2)
        + math.sinh(c0)
        * np.array([[math.cos(2 * theta), math.sin(2 * theta)], [math.sin(2 * theta), -math.cos(2 * theta)]])
    )
    (x0, y0), (x1, y1) = extent
    pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    if COMM.rank == 0:
        write_shape_samples(path, pts, np.tile([M[0, 0], M[0, 1], M[1, 1]], (4, 1)))
    COMM.barrier()


@pytest.mark.mpi
def test_region_eta1_relaxes_slower_by_the_predicted_factor(tmp_path):
    """Held wing (all margins anchored), uniform initial elongation c0 along PD, eta1 = 3 in the hinge
    and 1 in the blade. v = 0 with piecewise uniform M is the exact solution (the pressure jumps at
    the hinge-blade junction), so each region relaxes as the uniform ODE with its own eta1:
    c_hinge(t) = c_blade(t / 3). The continuous P1 M smears the jump in M over one cell layer at the
    junction, so the region averages converge to the ODE as O(h)."""
    shape_file = COMM.bcast(str(tmp_path / "M.h5") if COMM.rank == 0 else None)
    c0 = 0.6
    _uniform_shape_file(shape_file, c0)
    errors = []
    for h in (0.2, 0.1):
        raw = {
            "geometry": {**WING, "mesh_size": h},
            "model": {**PASSIVE, "eta1": {"hinge": 3.0}},
            "boundary": [{"name": n, "type": "anchored"} for n in ("hinge_end", "distal", "anterior", "posterior")],
            "initial": {"M": "file", "file": shape_file},
            "time": {"t_end": 0.6, "dt": 0.05},
            "output": {"interval": 0},
        }
        sim, out = _run(tmp_path, f"regions{h}", raw)
        assert "model.eta1" in sim.problem.coefficients.fields  # a DG0 field, not a Constant
        s = _series(out, "t", "regions/hinge/c", "regions/blade/c")
        t = s["t"]
        assert s["regions/hinge/c"][0] == pytest.approx(c0, rel=1e-12)
        hinge, blade = relax_ode(c0, t, 3.0), relax_ode(c0, t, 1.0)
        errors.append((np.max(np.abs(s["regions/hinge/c"] - hinge)), np.max(np.abs(s["regions/blade/c"] - blade))))
        # the measurable change: decay exponents in the ratio the ODE predicts (~ the eta1 ratio, 3)
        rate = np.log(c0 / s["regions/blade/c"][-1]) / np.log(c0 / s["regions/hinge/c"][-1])
        ode_rate = np.log(c0 / blade[-1]) / np.log(c0 / hinge[-1])
        assert ode_rate == pytest.approx(3.0, rel=0.05)
        assert rate == pytest.approx(ode_rate, rel=0.08 if h == 0.2 else 0.04)
    (eh0, eb0), (eh1, eb1) = errors
    assert eh1 < 0.65 * eh0 and eb1 < 0.65 * eb0  # first order in h
    assert eh1 < 4e-3 and eb1 < 1e-3


@pytest.mark.mpi
def test_expression_parameter_equals_constant(tmp_path):
    """eta1 and nu1 as expressions of x, Y (initial position) and t that equal constants reproduce the
    constant run."""
    base = {
        "geometry": {"nx": 4, "ny": 4},
        "loading": {"type": "stretch", "rate": 1.0, "ratio": 1.5},
        "time": {"t_end": 0.2, "dt": 0.05},
        "output": {"interval": 0},
    }
    const = {**base, "model": {**PASSIVE, "eta1": 2.0, "nu1": 0.1}}
    expr = {
        **base,
        "model": {
            **PASSIVE,
            "eta1": "2 * (1 + x * x) / (1 + x * x)",
            "nu1": "0.1 * exp(t - t) * (2 + cos(Y)) / (2 + cos(Y))",
        },
    }
    _, o1 = _run(tmp_path, "const", const)
    sim2, o2 = _run(tmp_path, "expr", expr)
    assert "eta1" not in sim2.problem.coefficients.constants  # compiled as an expression
    a, b = _series(o1, "c", "sigma", "M"), _series(o2, "c", "sigma", "M")
    assert a["c"][-1] > 0.1
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-10, atol=1e-12)


def test_friction_brinkman_profile(tmp_path):
    """Couette channel on a substrate: no elastic stress (gamma0 = kappa0 = 0), viscosity eta, friction xi.
    Force balance (Eq. 17) (eta / 2) u'' = xi u with u(0) = 0, u(H) = U: u = U sinh(y / l) / sinh(H / l),
    l = sqrt(eta / (2 xi)) (sigma_xy = eta D_xy = eta u' / 2)."""
    H, U, eta, xi = 1.0, 1.0, 1.0, 8.0
    ell = math.sqrt(eta / (2 * xi))
    prof = f"{U} * sinh(y / {ell}) / {math.sinh(H / ell)}"
    raw = {
        "geometry": {"shape": "channel", "length": 2.0, "height": H, "mesh_size": 0.08},
        "model": {"gamma0": 0.0, "kappa0": 0.0, "nu1": 0.0, "eta": eta, "xi": {"tissue": xi}},
        "boundary": [
            {"name": "bottom", "type": "anchored"},
            {"name": "top", "type": "velocity", "value": [U, 0.0]},
            {"name": "left", "type": "velocity", "value": [prof, 0.0]},
            {"name": "right", "type": "velocity", "value": [prof, 0.0]},
        ],
        "time": {"t_end": 1e-4, "dt": 1e-4, "scheme": "backward_euler"},
    }
    sim = Simulation(load_scene(raw=raw), MPI.COMM_SELF)
    pb = sim.problem
    assert "xi" in pb.model.coefficients
    pb.set_initial(M0)
    pb.prepare(0.0, 1e-4, None)
    assert pb.solve().converged
    v = pb.velocity()
    x = v.function_space.tabulate_dof_coordinates()
    vx = v.x.array.reshape(-1, 2)
    exact = U * np.sinh(x[:, 1] / ell) / math.sinh(H / ell)
    assert np.max(np.abs(vx[:, 0] - exact)) < 2e-4
    assert np.max(np.abs(vx[:, 1])) < 2e-4  # P2-P1 discretisation error, like v_x
    # without friction the profile would be linear: the difference is O(1)
    assert np.max(np.abs(x[:, 1] - exact)) > 0.3


def test_zero_values_stay_out_of_the_forms():
    raw = {"geometry": {"nx": 2, "ny": 2}, "model": {**PASSIVE, "xi": {"tissue": 0.0}, "zeta2": "0 * 3"}}
    sim = Simulation(load_scene(raw=raw), MPI.COMM_SELF)
    active = sim.problem.model.info["active"]
    assert "xi" not in active and "zeta2" not in active and "eta1" in active
    assert not sim.problem.coefficients.fields
    # a region table of the signal angle is a field; an all-equal table is a number
    raw = {
        "geometry": WING,
        "model": {**PASSIVE, "zetaQ": 1.0, "dmu": {"hinge": 0.5, "blade": 0.5}},
        "signal": {"phi": {"hinge": 0.0}},
    }
    cf = Simulation(load_scene(raw=raw), MPI.COMM_SELF).problem.coefficients
    assert set(cf.fields) == {"signal.phi"} and "dmu" in cf.constants
    phi = cf.fields["signal.phi"].x.array
    assert set(np.round(phi, 12)) == {0.0, round(math.pi / 2, 12)}  # the blade takes the default pi/2


def test_errors_name_the_problem(tmp_path):
    raw = {"geometry": WING, "model": {**PASSIVE, "eta1": {"hinge": 2.0, "thorax": 1.0}}}
    with pytest.raises(GeometryError, match="no region named 'thorax'.*blade.*hinge"):
        Simulation(load_scene(raw=raw), MPI.COMM_SELF)
    with pytest.raises(SceneError, match="model.eta1.hinge"):
        load_scene(raw={"model": {"eta1": {"hinge": "big"}}})
    with pytest.raises(SceneError, match="not physical"):
        load_scene(raw={"model": {"eta": {"hinge": -1.0}}})
    with pytest.raises(SceneError, match="initial.file"):
        load_scene(raw={"initial": {"M": "file"}})
    bad = tmp_path / "bad.h5"
    write_shape_samples(bad, np.zeros((3, 2)) + np.arange(3)[:, None], np.tile([1.0, 2.0, 1.0], (3, 1)))
    with pytest.raises(InitialShapeError, match="not positive definite at 3 sample"):
        read_shape_samples(bad)
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        f.create_dataset("points", data=np.zeros((2, 2)))
    with pytest.raises(InitialShapeError, match=r"lacks dataset\(s\) \['M'\]"):
        read_shape_samples(tmp_path / "empty.h5")


@pytest.mark.mpi
def test_initial_shape_round_trips_through_the_file(tmp_path):
    """A P1 field of M written at its nodes and read back is reproduced exactly; samples at other points
    reproduce any field linear in x exactly (linear interpolation on their triangulation)."""
    raw = {"geometry": {"shape": "disk", "radius": 1.0, "mesh_size": 0.25}, "model": PASSIVE}
    sim = Simulation(load_scene(raw=raw), COMM)
    pb = sim.problem

    def linear(x):
        return np.vstack([0.4 + 0.1 * x[0] + 0.05 * x[1], 0.03 * x[0] - 0.02 * x[1], 0.3 - 0.05 * x[0]])

    pb.set_initial(M0, linear)
    ref = pb.M_n.x.array.copy()
    samples = gather_shape_samples(pb.M_n)
    path = COMM.bcast(str(tmp_path / "nodes.h5") if COMM.rank == 0 else None)
    if COMM.rank == 0:
        write_shape_samples(path, *samples)
    COMM.barrier()
    sim.scene = replace(sim.scene, initial=replace(sim.scene.initial, M="file", file=path))
    pb.set_initial(M0, sim.initial_shape())
    assert COMM.allreduce(float(np.max(np.abs(pb.M_n.x.array - ref))), op=MPI.MAX) < 1e-14
    # scattered samples (a coarse grid covering the disk) of the same linear field
    g = np.linspace(-1.2, 1.2, 7)
    pts = np.array([(a, b) for a in g for b in g])
    path2 = COMM.bcast(str(tmp_path / "grid.h5") if COMM.rank == 0 else None)
    if COMM.rank == 0:
        write_shape_samples(path2, pts, linear(pts.T).T)
    COMM.barrier()
    sim.scene = replace(sim.scene, initial=replace(sim.scene.initial, file=path2))
    pb.set_initial(M0, sim.initial_shape())
    assert COMM.allreduce(float(np.max(np.abs(pb.M_n.x.array - ref))), op=MPI.MAX) < 1e-12
    # an XDMF P1 tensor field M (as in a run's fields.xdmf), written at two times: the last one is read
    P1t = dolfinx.fem.functionspace(sim.domain.mesh, ("Lagrange", 1, (2, 2)))
    Mt = dolfinx.fem.Function(P1t, name="M")
    path3 = COMM.bcast(str(tmp_path / "M.xdmf") if COMM.rank == 0 else None)
    with dolfinx.io.XDMFFile(COMM, path3, "w") as f:
        f.write_mesh(sim.domain.mesh)
        Mt.interpolate(lambda x: np.tile([[1.0], [0.0], [0.0], [1.0]], x.shape[1]))
        f.write_function(Mt, 0.0)
        Mt.interpolate(lambda x: (lambda m: np.vstack([m[0], m[1], m[1], m[2]]))(linear(x)))
        f.write_function(Mt, 1.0)
    sim.scene = replace(sim.scene, initial=replace(sim.scene.initial, file=path3))
    pb.set_initial(M0, sim.initial_shape())
    assert COMM.allreduce(float(np.max(np.abs(pb.M_n.x.array - ref))), op=MPI.MAX) < 1e-12
