"""fields.xdmf as ParaView reads it, and the two views of a run (DIR/view.py, `epimech view`).

A uniaxial stretch to a = 2 at constant area, then held (loading "stretch"): the flow is uniform,
so every node carries the series.h5 state, the tissue ends as the rectangle [0, a] x [0, 1/a] (up
to the scheme's error in a; its area is exactly 1), and v = 0 once the stretch is held.
The runs are written on 2 MPI ranks (and on 1, to check that the output does not depend on it).
ParaView's checks run its own Python (``pvpython tests/paraview_probe.py``) when it is installed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from runs import read_series

from epimech.run.output.field_frames import output_grids, output_times, read_frame
from epimech.run.paraview.offscreen import run_offscreen

pytestmark = pytest.mark.skipif(int(os.environ.get("PMI_SIZE", "1")) > 1, reason="spawns its own runs")

BIN = Path(sys.executable).parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
PROBE = Path(__file__).with_name("paraview_probe.py")
PVPYTHON, PVBATCH, XVFB = shutil.which("pvpython"), shutil.which("pvbatch"), shutil.which("xvfb-run")
needs_paraview = pytest.mark.skipif(PVPYTHON is None, reason="ParaView (pvpython) is not installed")
RATIO = 2.0
POINT_ARRAYS = {"v": 3, "p": 1, "M": 9, "c": 1, "theta": 1}
CELL_ARRAYS = {"sigma": 9, "Dr": 9, "entropy_production": 1, "region": 1}

SCENE = """
[geometry]
nx = 4
ny = 4
[loading]
type = "stretch"
rate = 1.0
ratio = {ratio}
[time]
t_end = {t_end}
dt = 0.05
[output]
interval = {interval}
"""


def run(tmp: Path, name: str, ranks: int, t_end: float = 1.0, interval: int = 5) -> Path:
    scene = tmp / f"{name}.toml"
    scene.write_text(SCENE.format(ratio=RATIO, t_end=t_end, interval=interval))
    out = tmp / name
    r = subprocess.run(launch(ranks, scene, out), env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


def launch(ranks: int, scene: Path, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "epimech.cli", "run", str(scene), "--out", str(out), "--no-progress"]
    return cli if ranks == 1 else [str(BIN / "mpiexec"), "-n", str(ranks), *cli]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[int, Path]:
    tmp = tmp_path_factory.mktemp("paraview")
    return {ranks: run(tmp, f"np{ranks}", ranks) for ranks in (2, 1)}


def probe(fields: Path) -> list[dict]:
    r = subprocess.run([PVPYTHON, str(PROBE), str(fields)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def output_rows(out: Path) -> tuple[dict, np.ndarray]:
    """series.h5 and the rows of its output times."""
    s = read_series(out)
    times = output_times(out / "fields.xdmf")
    rows = np.array([int(np.argmin(np.abs(s["t"] - t))) for t in times])
    assert np.allclose(s["t"][rows], times, rtol=0, atol=1e-12)
    return s, rows


def test_one_grid_per_output_with_every_field_independent_of_ranks(runs):
    """Each output is one grid with all fields; 2 ranks write what 1 rank writes (matched by node)."""
    s, rows = output_rows(runs[2])
    assert list(rows) == [0, 5, 10, 15, 20, len(s["t"]) - 1]  # every output.interval steps and the end
    frames = {n: read_frame(out / "fields.xdmf") for n, out in runs.items()}
    for n, f in frames.items():
        assert {k: v.shape[1:] for k, v in f.point_data.items()} == {
            "v": (2,),
            "p": (),
            "M": (2, 2),
            "c": (),
            "theta": (),
        }, n
        assert set(f.cell_data) == set(CELL_ARRAYS)
        assert np.all(f.cell_data["region"] == 1)  # the rectangle's one region, 'tissue'
    order = {n: np.lexsort(f.points.T) for n, f in frames.items()}
    assert np.allclose(frames[1].points[order[1]], frames[2].points[order[2]], rtol=0, atol=1e-12)
    for k in POINT_ARRAYS:
        a, b = frames[1].point_data[k][order[1]], frames[2].point_data[k][order[2]]
        assert np.allclose(a, b, rtol=0, atol=1e-9 * max(1.0, np.abs(a).max())), k
    # M is stored as a 3x3 tensor (zero third row and column): its yy component is series.h5's
    M = frames[2].point_data["M"]
    assert np.allclose(M, s["M"][-1], rtol=1e-9, atol=1e-12)


@needs_paraview
def test_paraview_reads_one_dataset_per_time_with_every_field(runs):
    out = runs[2]
    s, rows = output_rows(out)
    seen = probe(out / "fields.xdmf")
    assert [d["t"] for d in seen] == pytest.approx(list(s["t"][rows]), abs=1e-12)
    for d, row in zip(seen, rows, strict=True):
        assert d["type"] == "vtkUnstructuredGrid"  # one dataset, not a multiblock of one field each
        assert d["point_arrays"] == POINT_ARRAYS and d["cell_arrays"] == CELL_ARRAYS
        assert d["c_mean"] == pytest.approx(s["c"][row], rel=1e-9)  # the area mean of series.h5
        M = s["M"][row]
        assert d["M_mean"] == pytest.approx([M[0, 0], M[0, 1], 0, M[1, 0], M[1, 1], 0, 0, 0, 0], rel=1e-9, abs=1e-12)
        frame = read_frame(out / "fields.xdmf", d["t"])
        expect = np.max(np.linalg.norm(frame.point_data["v"], axis=1) * frame.point_data["c"])
        assert d["speed_times_c_max"] == pytest.approx(expect, rel=1e-9, abs=1e-12)  # a Calculator of v and c
    assert seen[2]["speed_times_c_max"] > 0.5  # while stretching
    x0, x1, y0, y1, _, _ = seen[-1]["bounds"]
    assert (x0, y0) == (0.0, 0.0)
    assert x1 * y1 == pytest.approx(1.0, rel=1e-9)  # constant area
    assert x1 == pytest.approx(RATIO, rel=1e-3)  # stretched to a L0 (up to the scheme's error)


@needs_paraview
def test_paraview_opens_a_run_killed_after_a_few_outputs(tmp_path):
    scene = tmp_path / "long.toml"
    scene.write_text(SCENE.format(ratio=RATIO, t_end=50.0, interval=1))
    out = tmp_path / "killed"
    p = subprocess.Popen(launch(2, scene, out), env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and p.poll() is None:
        index = out / "fields.xdmf"
        if index.exists() and index.read_text().count("<Time ") >= 4:
            break
        time.sleep(0.02)
    assert p.poll() is None, "the run ended before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    assert json.loads((out / "run.json").read_text())["status"] == "running"
    written = len(output_grids(out / "fields.xdmf"))
    seen = probe(out / "fields.xdmf")
    assert 4 <= len(seen) == written < 1000
    for d in seen:
        assert d["type"] == "vtkUnstructuredGrid" and d["point_arrays"] == POINT_ARRAYS
        assert d["cell_arrays"] == CELL_ARRAYS and d["points"] == 41


def red_fraction(png: Path) -> tuple[tuple[int, ...], float, float]:
    """(image shape, fraction of non-white pixels, fraction of red ones: the v arrows)."""
    import matplotlib.image

    img = matplotlib.image.imread(png)[..., :3]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    inked = np.mean(np.any(img < 0.9, axis=-1))
    return img.shape, float(inked), float(np.mean((r > 0.6) & (g < 0.35) & (b < 0.35)))


@pytest.mark.skipif(PVBATCH is None or (XVFB is None and not os.environ.get("DISPLAY")), reason="no pvbatch/X")
def test_view_script_renders_the_run_off_screen(runs, tmp_path):
    """pvbatch DIR/view.py: the tissue, coloured by c, with v arrows while it moves and none after."""
    out = runs[2]
    shots = {}
    for t in (0.5, 1.0):
        png = tmp_path / f"view-{t}.png"
        cmd = [PVBATCH, str(out / "view.py"), "--png", str(png), "--time", str(t), "--size", "800x500"]
        r = run_offscreen(cmd)
        assert r.returncode == 0, r.stderr
        shots[t] = red_fraction(png)
    for shape, inked, _ in shots.values():
        assert shape == (500, 800, 3) and inked > 0.05
    assert shots[0.5][2] > 1e-3 and shots[1.0][2] == 0.0  # v = 0 once the stretch is held


def test_epimech_view_draws_the_field_with_cell_shapes_and_velocity(runs, tmp_path, capsys):
    """`epimech view`: a 1200 x 750 PNG of the tissue, with v arrows while it moves and none after."""
    from epimech.cli import main

    shots = {}
    for t in (0.5, 1.0):
        png = tmp_path / f"view-{t}.png"
        assert main(["view", str(runs[2]), "--field", "c", "--time", str(t), "--out", str(png)]) == 0
        shots[t] = red_fraction(png)
    for shape, inked, _ in shots.values():
        assert shape == (750, 1200, 3) and inked > 0.05
    assert shots[0.5][2] > 1e-3 and shots[1.0][2] == 0.0  # v = 0 once the stretch is held
    assert main(["view", str(runs[2]), "--field", "sigma_xy", "--out", str(tmp_path / "s.png")]) == 0
    assert main(["view", str(runs[2]), "--field", "q"]) == 2
    assert "--field 'q': no such array or component; arrays: Dr, M, c," in capsys.readouterr().err


@needs_paraview
def test_view_script_ellipses_trace_the_cell_shape(runs):
    """The ring glyph of view.py, mapped by its RING_MAP, is the ellipse x^T M^-1 x = const, in the plane."""
    r = subprocess.run(
        [PVPYTHON, str(PROBE.with_name("paraview_ring_check.py")), str(runs[2] / "view.py")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    for relative_spread, height in json.loads(r.stdout.strip().splitlines()[-1]):
        assert relative_spread < 1e-2 and height < 1e-2


def test_region_cell_array_tags_the_wing_regions(tmp_path):
    """The wing (regions hinge = [-hinge_length, 0] x ..., blade x > 0): the cell array `region` holds
    each cell's tag, named in every grid's Information and in view.py."""
    from epimech.run.fem.simulation import Simulation
    from epimech.scene.schema import load_scene

    scene = load_scene(
        Path(__file__).parents[1] / "demos" / "scenes" / "wing.toml",
        ("geometry.mesh_size=0.4", "geometry.refine=[]", "time.t_end=0.02", "output.interval=0"),
    )
    with Simulation(scene) as sim:
        sim.run(tmp_path / "wing", progress=False)
        tags = sim.domain.regions
    frame = read_frame(tmp_path / "wing" / "fields.xdmf", 0.0)
    x = frame.points[frame.cells].mean(axis=1)[:, 0]  # cell centroids, initial configuration
    region = frame.cell_data["region"]
    assert np.all(region[x < 0] == tags["hinge"]) and np.all(region[x > 0] == tags["blade"])
    assert (x < 0).any() and (x > 0).any()
    names = f"{tags['hinge']} = hinge, {tags['blade']} = blade"
    assert all(
        g.find("Information[@Name='region']").get("Value") == names
        for g in output_grids(tmp_path / "wing" / "fields.xdmf")
    )
    assert f"Cell array ``region``: {names}." in (tmp_path / "wing" / "view.py").read_text()


def test_a_runs_fields_are_an_initial_shape_file(runs):
    """[initial] M = "file" reads the last M of a run's fields.xdmf (3x3 tensors) at its nodes."""
    from epimech.discretisation.initial_data import read_shape_samples

    points, M = read_shape_samples(runs[1] / "fields.xdmf")
    frame = read_frame(runs[1] / "fields.xdmf")
    assert np.array_equal(points, frame.points)
    Mf = frame.point_data["M"]
    assert np.array_equal(M, np.stack([Mf[:, 0, 0], Mf[:, 0, 1], Mf[:, 1, 1]], axis=1))
    assert np.all(M[:, 2] > 0.1)  # Myy of the stretched cells, not the zero a 2x2 padding would put there
