"""Checkpoint/restart: a run killed (SIGTERM, SIGKILL) and resumed, on the same or another rank count,
reproduces the uninterrupted run to 1e-12; outputs of a killed run stay readable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest
from runs import read_series, run_raw

from epimech.run.output.checkpoint import CheckpointError
from epimech.scene.schema import SceneError

pytestmark = pytest.mark.skipif(int(os.environ.get("PMI_SIZE", "1")) > 1, reason="spawns its own runs")

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}

SCENE = """
[geometry]
nx = 4
ny = 4
[model]
formulation = "{formulation}"
[[boundary]]
name = "left"
type = "velocity"
value = [0.0, 0.0]
[[boundary]]
name = "right"
type = "velocity"
value = ["1.0 * x", 0.0]
[time]
t_end = {t_end}
dt = 0.02
scheme = "{scheme}"
[output]
interval = 3
checkpoint_interval = 4
checkpoint_min_seconds = 0  # every interval, however fast the steps
[solver]
reuse_jacobian = false  # a kept Jacobian is not checkpointed: exact Newton makes restarts repeat to 1e-12
predictor = false  # nor is the predictor's history (a stop on SIGTERM checkpoints between intervals)
"""


def command(ranks: int, *args: str) -> list[str]:
    cli = [sys.executable, "-m", "epimech.cli", "run", *args, "--no-progress"]
    return cli if ranks == 1 else [str(BIN / "mpiexec"), "-n", str(ranks), *cli]


def start_and_kill(scene: Path, out: Path, ranks: int, sig: int, after_checkpoints: int = 2) -> int:
    """Start a run, send ``sig`` once run.log shows ``after_checkpoints`` checkpoints; its exit status."""
    p = subprocess.Popen(
        command(ranks, str(scene), "--out", str(out)),
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    log = out / "run.log"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and p.poll() is None:
        if log.exists() and log.read_text().count("checkpoint at") >= after_checkpoints:
            break
        time.sleep(0.02)
    assert p.poll() is None, f"the run ended before it could be killed: {p.stderr.read()}"
    p.send_signal(sig)
    p.wait(timeout=300)
    return p.returncode


def restart(out: Path, ranks: int) -> subprocess.CompletedProcess:
    return subprocess.run(command(ranks, "--restart", str(out)), env=ENV, capture_output=True, text=True, timeout=600)


def assert_same_series(a: dict, b: dict, atol: float = 1e-12) -> None:
    assert a["t"].shape == b["t"].shape
    for k in a:
        x, y = a[k], b[k]
        scale = max(1.0, float(np.nanmax(np.abs(x)))) if x.dtype.kind == "f" else 1.0
        assert np.allclose(x, y, rtol=0, atol=atol * scale, equal_nan=True), (k, np.nanmax(np.abs(x - y)))


def check_outputs_readable(out: Path) -> int:
    """series.h5 opens; every HDF5 dataset fields.xdmf points to exists; DOLFINx reads the last output."""
    with h5py.File(out / "series.h5", "r") as f:
        rows = f["t"].shape[0]
        assert np.all(np.isfinite(f["c"][...]))
    root = ET.parse(out / "fields.xdmf").getroot()
    items = [i.text.strip() for i in root.iter("DataItem") if i.get("Format") == "HDF"]
    assert items
    for item in items:
        file, _, dset = item.partition(":")
        with h5py.File(out / file, "r") as f:
            assert dset in f
    meshes = [g.get("Name") for g in root.find("Domain").findall("Grid[@Name='fields']/Grid")]  # one per output
    import dolfinx_solver  # noqa: F401

    import dolfinx
    from mpi4py import MPI

    last = out / "fields" / f"{int(meshes[-1].split('_')[1]):06d}.xdmf"  # one closed file pair per output
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, str(last), "r") as f:
        mesh = f.read_mesh(name=meshes[-1])
    assert mesh.topology.index_map(2).size_global == 64
    return rows


@pytest.mark.parametrize(
    "formulation,scheme,ranks_killed,ranks_resumed,sig",
    [
        ("log", "bdf2", 2, 1, signal.SIGTERM),
        ("direct", "midpoint", 1, 2, signal.SIGKILL),
    ],
)
def test_killed_run_resumes_to_the_uninterrupted_result(
    tmp_path, formulation, scheme, ranks_killed, ranks_resumed, sig
):
    scene = tmp_path / "clamped.toml"
    scene.write_text(SCENE.format(formulation=formulation, scheme=scheme, t_end=0.8))
    ref = tmp_path / "ref"
    r = subprocess.run(command(1, str(scene), "--out", str(ref)), env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr

    out = tmp_path / "run"
    rc = start_and_kill(scene, out, ranks_killed, sig)
    info = json.loads((out / "run.json").read_text())
    if sig == signal.SIGTERM:
        assert rc == 143
        assert info["status"] == "interrupted" and "resume with: epimech run --restart" in info["error"]
    else:
        assert rc in (-9, 137)  # killed: run.json still says running
        assert info["status"] == "running"
    rows_before = check_outputs_readable(out)
    assert 1 < rows_before < 41

    r = restart(out, ranks_resumed)
    assert r.returncode == 0, r.stderr
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed" and info["ranks"] == ranks_resumed
    assert info["restarts"][0]["previous_status"] == ("interrupted" if sig == signal.SIGTERM else "running")
    assert_same_series(read_series(ref), read_series(out))
    assert check_outputs_readable(out) == 41
    times = [
        float(g.find("Time").get("Value"))
        for g in ET.parse(out / "fields.xdmf").getroot().find("Domain").findall("Grid[@Name='fields']/Grid")
    ]
    ref_times = [
        float(g.find("Time").get("Value"))
        for g in ET.parse(ref / "fields.xdmf").getroot().find("Domain").findall("Grid[@Name='fields']/Grid")
    ]
    assert np.allclose(times, ref_times, rtol=0, atol=1e-12)  # no output lost or duplicated


def test_completed_run_can_be_extended_and_restart_checks(tmp_path):
    raw = {
        "geometry": {"nx": 2, "ny": 2},
        "loading": {"type": "stretch", "rate": 1.0, "ratio": 5.0},
        "time": {"t_end": 0.2, "dt": 0.05, "scheme": "bdf2"},
        "output": {"interval": 0, "checkpoint_interval": 0},
        "solver": {"reuse_jacobian": False, "predictor": False},
    }  # exact Newton from w_n: the restart repeats the run to 1e-12
    out = tmp_path / "a"
    run_raw(raw, out)
    from epimech.run.runner import restart_run

    with pytest.raises(SceneError, match=r"'model\.eta' cannot be changed on a restart"):
        restart_run(out, ["model.eta=2.0"], progress=False)
    summary = restart_run(out, ["time.t_end=0.4"], progress=False)
    assert summary.t == pytest.approx(0.4) and summary.steps == 8
    ref = tmp_path / "ref"
    run_raw({**raw, "time": {**raw["time"], "t_end": 0.4}}, ref)
    assert_same_series(read_series(ref), read_series(out))
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        restart_run(tmp_path, progress=False)


@pytest.mark.parametrize("inflow", ["initial", "uniform"])
def test_eulerian_periodic_run_restarts(tmp_path, inflow):
    """The Eulerian frame (fixed mesh, no displacement history) and the periodic reduced system restart
    too, also with the inflow state from a uniform companion run (whose state the checkpoint keeps)."""
    import tomllib

    from epimech.run.runner import make_run, restart_run
    from epimech.scene.schema import load_scene

    raw = tomllib.loads((Path(__file__).resolve().parents[1] / "demos" / "scenes" / "shear_flow.toml").read_text())
    raw.setdefault("discretisation", {})["inflow_M"] = inflow
    raw["output"] = {"interval": 0, "checkpoint_interval": 0}
    raw.setdefault("solver", {}).update(reuse_jacobian=False, predictor=False)  # restarts repeat to 1e-12
    for name, t_end in (("a", 0.5), ("ref", 1.0)):
        raw["time"]["t_end"] = t_end
        make_run(load_scene(raw=raw)).run(tmp_path / name, progress=False)
    restart_run(tmp_path / "a", ["time.t_end=1.0"], progress=False)
    assert_same_series(read_series(tmp_path / "ref"), read_series(tmp_path / "a"))


UNIFORM = {
    "loading": {"type": "stretch", "rate": 1.0, "ratio": 5.0},
    "solver": {"kind": "uniform"},
    "time": {"t_end": 3.0, "dt": 0.02, "scheme": "bdf2"},
    "output": {"checkpoint_interval": 25, "checkpoint_min_seconds": 0},
}


class Stop:
    """An observer that interrupts a run at ``step``: by SIGTERM to this process (the run writes a
    checkpoint and stops) or by an error (a crash after the last checkpoint)."""

    def __init__(self, step: int, how: str) -> None:
        self.step, self.how = step, how

    def __call__(self, run, t: float, step: int) -> None:
        if step == self.step:
            if self.how == "signal":
                os.kill(os.getpid(), signal.SIGTERM)
            else:
                from epimech.run.stepping.loop import SimulationError

                raise SimulationError(f"crash at step {step}")


@pytest.mark.parametrize("how", ["signal", "crash"])
def test_uniform_run_restarts_to_the_uninterrupted_result(tmp_path, how):
    """solver.kind = 'uniform' checkpoints like the 2D run: stopped by SIGTERM at step 60 (a
    checkpoint there) or crashed at step 70 (series.h5 holds 20 rows past the checkpoint at step 50,
    which the restart drops), the restarted run equals the uninterrupted one, row by row, exactly
    (through the breakpoint at the end of the stretch, t = ln 5, with BDF2's history)."""
    from epimech.run.output.checkpoint import RunInterrupted
    from epimech.run.runner import make_run, restart_run
    from epimech.run.stepping.loop import SimulationError
    from epimech.scene.schema import load_scene

    make_run(load_scene(raw=UNIFORM)).run(tmp_path / "ref", progress=False)  # in chunks, no observers
    out = tmp_path / "run"
    with pytest.raises(RunInterrupted if how == "signal" else SimulationError):
        make_run(load_scene(raw=UNIFORM)).run(out, progress=False, observers=[Stop(60 if how == "signal" else 70, how)])
    assert json.loads((out / "run.json").read_text())["status"] == ("interrupted" if how == "signal" else "failed")
    assert len(read_series(out)["t"]) == (61 if how == "signal" else 71)
    summary = restart_run(out, progress=False)
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "completed" and info["restarts"][0]["step"] == (60 if how == "signal" else 50)
    ref, got = read_series(tmp_path / "ref"), read_series(out)
    assert summary.steps == 151 and set(ref) == set(got)  # 150 steps of 0.02 and the one to t = ln 5
    for k in ref:
        assert np.array_equal(ref[k], got[k], equal_nan=True), k


def test_uniform_checkpoint_is_not_read_as_a_2d_one(tmp_path):
    from epimech.run.runner import make_run
    from epimech.scene.schema import load_scene

    make_run(load_scene(raw={**UNIFORM, "time": {"t_end": 0.1, "dt": 0.05}})).run(tmp_path / "u", progress=False)
    raw = {**UNIFORM, "solver": {"kind": "fem"}, "geometry": {"nx": 1, "ny": 1}}
    with pytest.raises(CheckpointError, match=r"is of a solver\.kind = 'uniform' run, the scene asks for 'fem'"):
        make_run(load_scene(raw=raw)).run(tmp_path / "u", progress=False, restart=True)


def test_checkpoint_min_seconds_skips_writes_but_not_the_fresh_starts(tmp_path):
    """output.checkpoint_min_seconds only decides whether a due checkpoint is written: a run that writes
    one at every interval and one that writes none before the end take the same steps (the kept
    Jacobian, the predictor and the step history restart at every interval in both), so their series are identical,
    2D (with Jacobian reuse) and uniform."""
    from epimech.run.runner import make_run
    from epimech.scene.schema import load_scene

    two_d = (
        SCENE.format(formulation="direct", t_end=0.32, scheme="bdf2")
        .replace("reuse_jacobian = false", "")
        .replace("predictor = false", "")
    )
    for name, raw in (
        ("2d", tomllib.loads(two_d)),
        ("uniform", {**UNIFORM, "time": {**UNIFORM["time"], "t_end": 1.0}}),
    ):
        runs = {}
        for wait in (0.0, 1e9):
            out = tmp_path / f"{name}-{wait:g}"
            scene = load_scene(raw={**raw, "output": {**raw["output"], "checkpoint_min_seconds": wait}})
            make_run(scene).run(out, progress=False)
            runs[wait] = (read_series(out), (out / "run.log").read_text().count("checkpoint at"))
        (every, n_every), (end, n_end) = runs[0.0], runs[1e9]
        steps = len(every["t"]) - 1
        assert n_end == 1 and n_every == 1 + steps // raw["output"]["checkpoint_interval"], name
        assert set(every) == set(end)
        for k in every:
            assert np.array_equal(every[k], end[k], equal_nan=True), (name, k)
