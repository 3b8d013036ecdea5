"""The wing demo scene: PD elongation then relaxation, and the same answer on 1 and 2 ranks."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "demos" / "scenes" / "wing.toml"
#: a coarse, short version of the demo: the whole contraction (t < 1), then 0.4 of relaxation
COARSE = ["geometry.mesh_size=0.35", "geometry.refine=[]", "time.dt=0.1", "time.t_end=1.4"]
KEYS = (
    "t",
    "c",
    "area",
    "regions/blade/c",
    "regions/blade/theta",
    "regions/hinge/c",
    "regions/blade/sigma",
    "regions/hinge/Dr",
    "M",
)

RUN = """
import sys
from pathlib import Path
from mpi4py import MPI
from epimech.scene.schema import load_scene
from epimech.run.fem.simulation import Simulation
with Simulation(load_scene(sys.argv[1], sys.argv[3:]), MPI.COMM_WORLD) as sim:
    sim.run(Path(sys.argv[2]), progress=False)
"""


#: a run on every rank, then work on rank 0 alone that makes the garbage collector run there (as a
#: script's analysis and plots do) while the simulation sits in a reference cycle: without close(),
#: rank 0 would tear the solver down (collective MUMPS/SNES destroys) while rank 1 is at exit.
CLOSE_THEN_RANK0 = """
import sys
from pathlib import Path
from mpi4py import MPI
from epimech.scene.schema import load_scene
from epimech.discretisation.problem import petsc_objects
from epimech.run.fem.simulation import Simulation


def main() -> int:
    comm = MPI.COMM_WORLD
    out = Path(sys.argv[1])
    scene = load_scene(raw={"geometry": {"nx": 2, "ny": 2}, "time": {"t_end": 0.04}, "output": {"interval": 0}})
    with Simulation(scene, comm) as sim:
        sim.run(out, progress=False)
        objects = petsc_objects(sim.problem)
    destroyed = all(o.handle == 0 for o in objects)
    holder = {"sim": sim}
    holder["self"] = holder  # only the garbage collector frees the simulation now
    del sim, holder
    if comm.rank != 0:
        return 0
    for _ in range(200_000):  # garbage with cycles: the collector runs, on rank 0 only
        a = []
        a.append(a)
    (out / f"closed-{comm.size}.txt").write_text(f"{len(objects)} {destroyed}")
    return 0


sys.exit(main())
"""


def test_close_then_rank0_only_work_does_not_deadlock(tmp_path):
    """Under 2 ranks: leaving ``with Simulation(...)`` destroys the solver on both ranks, and rank 0's
    work afterwards (while rank 1 exits) finishes."""
    mpiexec = _mpiexec()
    if mpiexec is None:
        pytest.skip("no mpiexec")
    script = tmp_path / "close.py"
    script.write_text(CLOSE_THEN_RANK0)
    out = tmp_path / "run"
    r = subprocess.run(
        [mpiexec, "-n", "2", sys.executable, str(script), str(out)],
        env=_child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    count, destroyed = (out / "closed-2.txt").read_text().split()
    assert int(count) >= 4 and destroyed == "True"


def _read(out: Path) -> dict[str, np.ndarray]:
    with h5py.File(out / "series.h5") as f:
        return {k: f[k][:] for k in KEYS}


def _mpiexec() -> str | None:
    exe = Path(sys.executable).with_name("mpiexec")
    return str(exe) if exe.exists() else shutil.which("mpiexec")


def _child_env() -> dict[str, str]:
    """The environment for a child mpiexec: none of this process's MPI launcher variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "PMIX_", "HYDRA_", "MPI_"))}
    return env | {"OMP_NUM_THREADS": "1"}


def test_wing_elongates_along_pd_and_agrees_on_1_and_2_ranks(tmp_path):
    mpiexec = _mpiexec()
    if mpiexec is None:
        pytest.skip("no mpiexec")
    env = _child_env()
    script = tmp_path / "run.py"
    script.write_text(RUN)
    outs = {}
    for n in (1, 2):
        outs[n] = tmp_path / f"np{n}"
        cmd = [mpiexec, "-n", str(n), sys.executable, str(script), str(SCENE), str(outs[n]), *COARSE]
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
    a, b = _read(outs[1]), _read(outs[2])
    for k in KEYS:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-7, atol=1e-9, err_msg=k)
    # physics: blade cells elongate along PD (theta = 0) while the hinge contracts (t < 1), then relax
    t, c, th = a["t"], a["regions/blade/c"], a["regions/blade/theta"]
    i_hold = int(np.argmin(abs(t - 1.0)))
    assert t[i_hold] == pytest.approx(1.0)  # the breakpoint of the scene is hit exactly
    assert np.all(np.diff(c[: i_hold + 1]) > 0) and np.all(np.diff(c[i_hold:]) < 0)
    assert c[i_hold] > 0.1 and np.max(np.abs(th[1:])) < 0.02
    assert a["regions/hinge/c"][i_hold] > c[i_hold]  # the narrow hinge is stretched most
    # incompressible up to the P1 mesh motion of the P2 velocity: O(h^2), 0.9 % at this h, 0.1 % in the demo
    assert abs(a["area"][-1] / a["area"][0] - 1) < 1.5e-2


def test_wing_demo_on_2_ranks_finishes_and_relaxes_with_tau_r(tmp_path):
    """The driver script under mpiexec -n 2: rank 0 analyses and plots while rank 1 has finished (the
    collective solver teardown must not deadlock), and the blade's fitted relaxation time is tau_r."""
    mpiexec = _mpiexec()
    if mpiexec is None:
        pytest.skip("no mpiexec")
    env = _child_env()
    out = tmp_path / "wing"
    cmd = [
        mpiexec,
        "-n",
        "2",
        sys.executable,
        str(ROOT / "demos" / "wing_morphogenesis.py"),
        "--out",
        str(out),
        "--set",
        "geometry.mesh_size=0.35",
        "--set",
        "geometry.refine=[]",
        "--set",
        "time.dt=0.05",
        "--set",
        "time.t_end=3.0",
    ]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "summary.json").read_text())
    assert res["ranks"] == 2
    assert abs(res["relative_difference_to_tau_r"]) < 0.05
    # the figures go into the run directory (the committed gallery only with --figures docs/figures)
    assert (out / "wing_maps.png").stat().st_size > 0 and (out / "wing_elongation.png").stat().st_size > 0
