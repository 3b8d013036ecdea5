"""Named failures: scenes that really trigger each one stop with a message naming the cause, the time
and the place, and keep the outputs written so far (run.json says why)."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest
from runs import read_series, run_raw, stretch_scene

from epimech.run.stepping.loop import SimulationError
from epimech.scene.schema import SceneError, load_scene


def assert_outputs_kept(out, rows: int, error: str) -> None:
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and info["error"] == error
    with h5py.File(out / "series.h5", "r") as f:
        assert f["t"].shape == (rows,)
    for item in ET.parse(out / "fields.xdmf").getroot().iter("DataItem"):
        file, _, dset = item.text.strip().partition(":")
        with h5py.File(out / file, "r") as f:
            assert dset in f


def clamped(formulation: str, **time) -> dict:
    """Clamped grips pulled at lam = 5 (non-uniform flow, strongest at the grips' corners)."""
    return {
        "geometry": {"nx": 4, "ny": 4},
        "model": {"formulation": formulation, "eta": 0.1, "nu1": 0.0},
        "boundary": [
            {"name": "left", "type": "velocity", "value": [0.0, 0.0]},
            {"name": "right", "type": "velocity", "value": ["5 * x", 0.0]},
        ],
        "time": {"t_end": 0.15, "dt": 0.05, "scheme": "backward_euler", "max_cutbacks": 0, **time},
        # exact Newton: the node named as losing SPD is a round-off tie between mirror-image corners
        "solver": {"petsc_options": {"snes_linesearch_type": "bt"}, "reuse_jacobian": False},
        "output": {"interval": 1},
    }


def test_direct_formulation_losing_spd_is_named_and_log_keeps_it(tmp_path):
    """Backward Euler at lam dt = 0.25: the direct M becomes indefinite at a node (a grip corner,
    named at its place at the start of the step: x = 1.78 at t = 0.1); log M cannot."""
    with pytest.raises(
        SimulationError,
        match=r"M lost positive-definiteness at x = \(1\.7\d+, [-\d.e]+\) \(smallest eigenvalue -\d.*\) "
        r"at t = 0\.1 with dt = 0\.05 after 0 cut-backs",
    ):
        run_raw(clamped("direct"), tmp_path / "direct")
    s = read_series(tmp_path / "direct")
    assert np.all(s["min_eig_M"] > 0)  # the rows before the failure: all SPD
    info = json.loads((tmp_path / "direct" / "run.json").read_text())
    assert_outputs_kept(tmp_path / "direct", 3, info["error"])
    run_raw(clamped("log"), tmp_path / "log")
    s = read_series(tmp_path / "log")
    assert len(s["t"]) == 4 and np.all(s["min_eig_M"] > 0)


def test_spd_loss_is_retried_then_named(tmp_path):
    """The same direct scene with cut-backs allowed: the indefinite end state of the step from t = 0.1
    is rejected before it is accepted and the step retried at dt/2, dt/4, dt/8 (the log says so);
    here the direct M is indefinite at the grip corner for every dt (its smallest eigenvalue tends to 0
    with dt, it does not turn positive), so the run stops after time.max_cutbacks halvings, naming it."""
    out = tmp_path / "retry"
    with pytest.raises(SimulationError, match=r"M lost positive-definiteness at x = .* after 3 cut-backs") as e:
        run_raw(clamped("direct", max_cutbacks=3), out)
    log = (out / "run.log").read_text()
    for dt, dt_new in (("0.05", "0.025"), ("0.025", "0.0125"), ("0.0125", "0.00625")):
        assert re.search(rf"M lost positive-definiteness at x = .* with dt = {dt}; retrying with dt = {dt_new}", log)
    s = read_series(out)
    assert np.all(s["min_eig_M"] > 0)
    assert_outputs_kept(out, len(s["t"]), str(e.value))


def test_nan_in_the_residual_is_named_with_field_and_place(tmp_path):
    """A traction that is NaN on the top boundary: the step fails naming NaN, the equation and the point
    (a dof of a cell on the top: the test functions that vanish there still get 0 * NaN)."""
    raw = {
        "geometry": {"nx": 2, "ny": 2},
        "boundary": [
            {"name": "bottom", "type": "velocity", "value": [0.0, 0.0]},
            {"name": "top", "type": "traction", "value": [0.0, "sqrt(x - 2)"]},
        ],
        "time": {"t_end": 0.1, "dt": 0.01, "max_cutbacks": 1},
        "output": {"interval": 1},
    }
    with pytest.raises(
        SimulationError,
        match=r"DIVERGED_FUNCTION_NANORINF: NaN or Inf in the residual, first in "
        r"the v\[1\] equation at x = \([\d.]+, (0\.75|1)\).* at t = 0 with dt = "
        r"0\.005 after 1 cut-backs",
    ):
        run_raw(raw, tmp_path / "nan")
    info = json.loads((tmp_path / "nan" / "run.json").read_text())
    assert_outputs_kept(tmp_path / "nan", 1, info["error"])


def fold(max_cutbacks: int) -> dict:
    """The right side pushed left at speed 2.4 (it reaches the left side at t = 1/2.4)."""
    return {
        "geometry": {"nx": 2, "ny": 2},
        "model": {"formulation": "log", "incompressible": False},
        "boundary": [
            {"name": "left", "type": "velocity", "value": [0.0, 0.0]},
            {"name": "right", "type": "velocity", "value": [-2.4, 0.0]},
        ],
        "time": {"t_end": 0.5, "dt": 0.5, "max_cutbacks": max_cutbacks},
        "output": {"interval": 1},
    }


def test_inverted_cell_is_named(tmp_path):
    """The right side pushed left by 1.2 in one midpoint step (the midpoint configuration is still
    valid, the end one is folded): the run stops naming the inverted cell's place."""
    with pytest.raises(
        SimulationError,
        match=r"a mesh cell inverted near x = \(-?[\d.]+, [\d.]+\) \(Lagrangian frame\) at t = 0 with dt = 0\.5 "
        r"after 0 cut-backs",
    ):
        run_raw(fold(0), tmp_path / "fold")
    info = json.loads((tmp_path / "fold" / "run.json").read_text())
    assert_outputs_kept(tmp_path / "fold", 1, info["error"])


def test_inverted_cell_is_retried_with_a_smaller_step(tmp_path):
    """The right side pulled in at v = -2.5 sin(2 pi t): one midpoint step of 0.5 takes v at its
    peak and folds the mesh, two steps of 0.25 do not (the exact motion stops at x = 0.2). The folded
    end state is rejected before it is accepted and the step retried at dt = 0.25: the run equals one
    made with dt = 0.25 from the start (the rejected attempt leaves nothing behind)."""
    raw = fold(2)
    raw["boundary"][1]["value"] = ["-2.5 * sin(2 * pi * t)", 0.0]
    summary = run_raw(raw, tmp_path / "retried")
    assert summary.cutbacks == 1
    raw["time"]["dt"] = 0.25
    run_raw(raw, tmp_path / "small")
    a, b = read_series(tmp_path / "retried"), read_series(tmp_path / "small")
    assert np.array_equal(a["t"], b["t"]) and list(a["cutbacks"]) == [0, 1, 0]
    for k in ("area", "M", "c", "sigma"):
        assert np.allclose(a[k][1:], b[k][1:], rtol=1e-12, atol=1e-14), k


def test_bad_toml_and_bad_formulation_are_named(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[model\neta = 1\n")
    with pytest.raises(SceneError, match=r"is not valid TOML"):
        load_scene(bad)
    with pytest.raises(SceneError, match=r"'model\.formulation' = 'exp': expected one of \['direct', 'log'\]"):
        load_scene(raw={"model": {"formulation": "exp"}})
    with pytest.raises(SceneError, match=r"'output\.checkpoint_interval' = -1: must be >= 0"):
        load_scene(raw={"output": {"checkpoint_interval": -1}})


def test_nonfinite_m_names_the_node():
    """The end-of-step check (of the step's end state, before it is accepted): a NaN in the nodal M
    is reported with that node's position."""
    from epimech.run.fem.simulation import Simulation

    raw = {"geometry": {"nx": 1, "ny": 1}, "boundary": [{"name": "left", "type": "anchored"}]}
    sim = Simulation(load_scene(raw=raw))  # (anchored: a free body on one cell has no rotation tie)
    pb = sim.problem
    pb.set_initial(0.3)
    assert sim.check_step() is None
    x = pb.M_n.function_space.tabulate_dof_coordinates()
    pb.w.x.array[pb._M_dofs[3 * 2 + 1]] = np.inf  # the iterate: the end state of a step
    assert sim.check_step() == f"NaN or Inf in M at x = ({x[2, 0]:.4g}, {x[2, 1]:.4g})"


def test_closed_simulation_has_destroyed_its_solver(tmp_path):
    """Leaving ``with`` destroys the solver's PETSc objects (collective teardown at a known point, on
    every rank), twice is harmless, a closed run refuses to run again, and nothing else keeps the
    problem alive: dropping the simulation frees it by reference counting alone (a leak held ~20 MPI
    communicators per run, and MPICH has 2048: a batch of ~100 runs in one process aborted)."""
    import weakref

    from epimech.discretisation.problem import petsc_objects
    from epimech.run.fem.simulation import Simulation

    from petsc4py import PETSc

    with Simulation(load_scene(raw={**stretch_scene(nx=1, t_end=0.02), "output": {"interval": 0}})) as sim:
        summary = sim.run(tmp_path / "a", progress=False)
        objects = petsc_objects(sim.problem)
        assert summary.t == pytest.approx(0.02) and all(o.handle for o in objects)
        assert isinstance(objects[0], PETSc.SNES) and sum(isinstance(o, PETSc.Mat) for o in objects) >= 1
    assert sim.closed and all(o.handle == 0 for o in objects)
    sim.close()
    with pytest.raises(SimulationError, match="closed"):
        sim.run(tmp_path / "b", progress=False)
    problem = weakref.ref(sim.problem)
    del sim
    assert problem() is None
