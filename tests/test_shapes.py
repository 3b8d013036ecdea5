"""`epimech shapes`: label images to cell shapes, stresses and an initial shape field.

References that do not come from the code under test: the affine image of a regular hexagon
(c = 2 ln lam, theta = phi), the exact moments of a pixel rectangle, an ellipse drawn in pixels
(x^T M^-1 x = 1), and the closed form of the isotropic energy's deviatoric stress
sigma_e' = Gamma(c) sinh(c) Theta (Eq. 8, Gamma of Eq. 18).
"""

from __future__ import annotations

import csv
import math

import h5py
import numpy as np
import pytest
from runs import read_series, run_raw

from epimech.cli import main
from epimech.discretisation.initial_data import read_shape_samples
from epimech.experiments.cell_shapes import COLUMNS, MIN_PIXELS, cell_table, measure_cells
from epimech.experiments.cell_stress import ModelNumbersError, ShapeStress
from epimech.experiments.label_image import (
    NotALabelImageError,
    PixelSizeError,
    UnreadableImageError,
    read_label_image,
)
from epimech.experiments.segmentation import run_shapes, segment
from epimech.experiments.shape_field import ShapeFieldError, mean_shape
from epimech.experiments.synthetic import stretched_hexagons
from epimech.physics.parameters import junction_strength
from epimech.scene import load_scene

from mpi4py import MPI

LAM, PHI = 1.3, 0.5  # stretch and its direction of the synthetic packing
CELL_PX = 400  # pixels per cell
PIXEL = 1.0 / math.sqrt(CELL_PX)  # unit cell area in scene units


@pytest.fixture(scope="module")
def packing() -> np.ndarray:
    return stretched_hexagons((240, 300), CELL_PX, LAM, PHI)


@pytest.fixture(scope="module")
def default_stress() -> ShapeStress:
    return ShapeStress(load_scene(raw={}).model)


def _angle_diff(a: np.ndarray | float, b: float) -> np.ndarray:
    """Difference of axis angles modulo pi, in (-pi/2, pi/2]."""
    return (np.asarray(a) - b + math.pi / 2) % math.pi - math.pi / 2


def test_stretched_hexagons_give_their_c_and_theta(packing, default_stress):
    seg = segment(packing, PIXEL, load_scene(raw={}))
    g, t = seg.table.geometry, seg.table
    ok = ~g.flagged
    assert ok.sum() > 100
    c_exact = 2.0 * math.log(LAM)
    # every cell: pixelation of ~400-pixel cells moves c by ~0.03 at most, theta by ~0.02 rad
    assert np.max(np.abs(t.c[ok] - c_exact)) < 0.05
    assert np.max(np.abs(_angle_diff(t.theta[ok], PHI))) < 0.05
    assert abs(np.median(t.c[ok]) - c_exact) < 0.01
    # the area-weighted mean tensor: pixel noise averages out
    assert abs(seg.mean["mean_c"] - c_exact) < 5e-3
    assert abs(_angle_diff(seg.mean["mean_theta"], PHI)) < 5e-3
    assert np.allclose(g.area[ok], 1.0, rtol=0.02)  # cells of CELL_PX pixels of side 1/sqrt(CELL_PX)


def test_a_pixel_rectangle_has_its_exact_moments():
    labels = np.zeros((20, 30), dtype=np.int32)
    labels[2:9, 3:19] = 1  # 7 rows (y) x 16 columns (x)
    labels[12:18, 20:29] = 2
    g = measure_cells(labels, pixel_size=0.5)
    w, h = 16 * 0.5, 7 * 0.5
    mu = np.diag([w * w / 12.0, h * h / 12.0])  # the second moment of a w x h rectangle per unit area
    M = mu * (w * h) / (math.pi * math.sqrt(np.linalg.det(mu)))
    assert np.allclose(g.M[0], M, rtol=1e-12, atol=1e-14)
    assert g.area[0] == pytest.approx(w * h)
    assert np.allclose(g.centroid[0], [(3 + 8) * 0.5, (20 - 2 - 3.5) * 0.5])  # y up: row 0 is the top


def test_an_ellipse_in_pixels_is_x_M_inv_x_equal_one():
    a, b, ang = 60.0, 25.0, 0.7
    rows, cols = np.indices((200, 200))
    x, y = cols + 0.5 - 100.0, 200 - rows - 0.5 - 100.0
    u = math.cos(ang) * x + math.sin(ang) * y
    v = -math.sin(ang) * x + math.cos(ang) * y
    labels = np.where((u / a) ** 2 + (v / b) ** 2 <= 1.0, 1, 2).astype(np.int32)  # the rest: another label
    g = measure_cells(labels)
    R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    assert np.allclose(g.M[0], R @ np.diag([a * a, b * b]) @ R.T, rtol=3e-3, atol=3e-3 * a * a)
    assert math.pi * math.sqrt(np.linalg.det(g.M[0])) == pytest.approx(g.area[0], rel=1e-12)


def test_stress_is_the_isotropic_energys_closed_form(packing):
    """dev sigma_e = Gamma(c) sinh(c) Theta(theta) with Gamma(c) = gamma0 / (2 sqrt(s cosh c)) + 2 pi kappa0,
    s = sqrt(det M) (Eq. 8; the incompressible model has no area term); pressure = -tr sigma_e / 2."""
    scene = load_scene(raw={"model": {"gamma0": 0.3, "kappa0": 0.05}})
    g = measure_cells(packing, PIXEL)
    t = cell_table(g, ShapeStress(scene.model))
    p = {"gamma0": 0.3, "kappa0": 0.05}
    for i in np.flatnonzero(~g.flagged)[:20]:
        s = math.sqrt(np.linalg.det(g.M[i]))
        G = junction_strength(t.c[i], {**p, "M0": s})
        th = t.theta[i]
        Theta = np.array([[math.cos(2 * th), math.sin(2 * th)], [math.sin(2 * th), -math.cos(2 * th)]])
        S = t.sigma[i]
        assert np.allclose(S - 0.5 * np.trace(S) * np.eye(2), G * math.sinh(t.c[i]) * Theta, atol=1e-12)
        assert t.pressure[i] == pytest.approx(-0.5 * np.trace(S), abs=1e-14)
        # sigma_e commutes with M: the principal stress axes are the cell axes (the paper's point)
        assert np.allclose(S @ g.M[i], g.M[i] @ S, atol=1e-12)


def test_compressible_pressure_has_the_area_term(packing):
    """With K (compressible model) sigma_e gains K (A - A0) I: d(A f)/dA of f = K (A - A0)^2 / (2 A)
    (Eq. 5); the pressure drops by K (A - A0), the deviator is unchanged."""
    g = measure_cells(packing, PIXEL * 1.1)  # cells of area 1.21 against A0 = 1
    K, A0 = 7.0, 1.0
    inc = cell_table(g, ShapeStress(load_scene(raw={}).model))
    comp = cell_table(g, ShapeStress(load_scene(raw={"model": {"incompressible": False, "K": K, "A0": A0}}).model))
    assert np.allclose(comp.pressure - inc.pressure, -K * (g.area - A0), rtol=1e-12, atol=1e-12)
    assert np.allclose(comp.sigma - inc.sigma, (K * (g.area - A0))[:, None, None] * np.eye(2), atol=1e-12)


def test_flags_border_background_and_small_cells():
    labels = np.ones((40, 40), dtype=np.int32)
    labels[10:30, 10:30] = 2  # interior cell
    labels[15:25, 15:25] = 3  # inside 2, touches nothing else
    labels[0:5, 0:5] = 4  # image corner: border
    labels[32:38, 32:38] = 0  # a hole: background next to cell 1
    labels[12:14, 12:14] = 5  # 4 pixels inside cell 2: small
    g = measure_cells(labels)
    reason = dict(zip(g.ids.tolist(), g.reason.tolist(), strict=True))
    assert reason == {1: "border+background", 2: "", 3: "", 4: "border", 5: "small"}
    assert g.pixels[g.ids.tolist().index(5)] < MIN_PIXELS
    # only unflagged cells (2, 3) enter the average
    i = np.flatnonzero(~g.flagged)
    assert np.allclose(mean_shape(g), np.einsum("n,nij->ij", g.area[i], g.M[i]) / g.area[i].sum())


def test_shapes_command_writes_table_map_and_field(tmp_path, packing):
    np.save(tmp_path / "cells.npy", packing)
    out = tmp_path / "out"
    assert main(["shapes", str(tmp_path / "cells.npy"), "--pixel-size", str(PIXEL), "--out", str(out)]) == 0
    with open(out / "cells.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(COLUMNS)
    assert len(rows) == len(np.unique(packing))
    assert (out / "shapes.png").stat().st_size > 10_000
    pts, M = read_shape_samples(out / "shape_field.h5")  # the reader of [initial] M = "file"
    assert pts.shape[1] == 2 and M.shape == (len(pts), 3)
    assert np.all(pts[:, 0] > 0) and np.all(pts[:, 0] < 300 * PIXEL)
    with h5py.File(out / "shape_field.h5") as f:
        assert f.attrs["format"] == "epimech-shape-samples"
        assert np.all(f["cells"][:] >= 1)
    # a second run into the same directory is refused, and the first output stays
    assert main(["shapes", str(tmp_path / "cells.npy"), "--out", str(out)]) == 2
    assert (out / "cells.csv").is_file()


def test_a_run_starts_from_the_shape_field(tmp_path, packing):
    """shape_field.h5 is the initial M of a 2D run: its c and theta are the packing's."""
    W, H = 300 * PIXEL, 240 * PIXEL
    run_shapes_out = tmp_path / "shapes"
    np.save(tmp_path / "cells.npy", packing)
    run_shapes(tmp_path / "cells.npy", run_shapes_out, pixel_size=PIXEL)
    scene = {
        "geometry": {"length": W, "height": H, "nx": 4, "ny": 3},
        "initial": {"M": "file", "file": str(run_shapes_out / "shape_field.h5")},
        "time": {"t_end": 0.01, "dt": 0.01},
        "output": {"interval": 0},
    }
    run_raw(scene, tmp_path / "run", comm=MPI.COMM_SELF)
    s = read_series(tmp_path / "run", comm=MPI.COMM_SELF)
    assert s["c"][0] == pytest.approx(2.0 * math.log(LAM), abs=0.01)
    assert abs(_angle_diff(s["theta"][0], PHI)) < 0.01
    assert math.pi * math.sqrt(np.linalg.det(s["M"][0])) == pytest.approx(1.0, rel=0.02)  # unit cell area


def test_tif_and_png_label_images_are_read(tmp_path, packing):
    import imageio.v3 as iio
    import tifffile

    tifffile.imwrite(tmp_path / "a.tif", packing.astype(np.uint16))
    iio.imwrite(tmp_path / "a.png", packing.astype(np.uint16))
    tifffile.imwrite(tmp_path / "stack.tiff", packing[None].astype(np.uint32))  # a one-plane stack
    for name in ("a.tif", "a.png", "stack.tiff"):
        assert np.array_equal(read_label_image(tmp_path / name), packing), name


@pytest.mark.parametrize(
    "array, match",
    [
        (np.random.default_rng(0).random((20, 20)), "float64 pixels"),
        (np.ones((20, 20), dtype=np.int32), "single label"),
        (np.zeros((20, 20), dtype=np.int32), "empty"),
        (np.zeros((0, 0), dtype=np.int32), "empty"),
        (np.ones((20, 20), dtype=bool), "boolean"),
        (np.zeros((20, 20, 3), dtype=np.uint8) + np.arange(3), "RGB"),
        (-np.ones((20, 20), dtype=np.int32), "negative"),
    ],
)
def test_not_a_label_image_is_named(tmp_path, array, match):
    np.save(tmp_path / "x.npy", array)
    with pytest.raises(NotALabelImageError, match=match):
        read_label_image(tmp_path / "x.npy")


def test_unreadable_files_are_named(tmp_path):
    (tmp_path / "broken.tif").write_bytes(b"not a tiff at all")
    (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
    for name, match in (
        ("broken.tif", "cannot be read as tifffile"),
        ("broken.png", "cannot be read as imageio"),
        ("missing.npy", "does not exist"),
        ("cells.jpg", "unknown suffix"),
    ):
        with pytest.raises(UnreadableImageError, match=match):
            read_label_image(tmp_path / name)


@pytest.mark.parametrize("size", [0.0, -1.0, math.nan, math.inf])
def test_pixel_size_must_be_positive(tmp_path, packing, size):
    with pytest.raises(PixelSizeError, match="pixel size"):
        segment(packing, size, load_scene(raw={}))
    np.save(tmp_path / "cells.npy", packing)
    out = tmp_path / "out"
    assert main(["shapes", str(tmp_path / "cells.npy"), "--pixel-size", str(size), "--out", str(out)]) == 2
    assert not out.exists()  # nothing written on bad input


def test_all_flagged_and_field_coefficients_are_named(packing):
    tiny = np.arange(1, 4 * 4 + 1, dtype=np.int32).reshape(4, 4)  # 16 one-pixel cells: all border/small
    with pytest.raises(ShapeFieldError, match="all 16 cells are flagged"):
        segment(tiny, 1.0, load_scene(raw={}))
    with pytest.raises(ModelNumbersError, match="model.gamma0"):
        ShapeStress(load_scene(raw={"model": {"gamma0": "0.1 + 0.01 * x"}}).model)


@pytest.mark.mpi
def test_shapes_command_under_mpi_writes_once(shared_tmp, packing):
    """Under mpiexec rank 0 measures and writes; every rank returns its status (and bad input's)."""
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        np.save(shared_tmp / "cells.npy", packing)
        np.save(shared_tmp / "float.npy", packing.astype(float))
    comm.barrier()
    out = shared_tmp / "out"
    assert main(["shapes", str(shared_tmp / "cells.npy"), "--pixel-size", str(PIXEL), "--out", str(out)]) == 0
    assert main(["shapes", str(shared_tmp / "float.npy"), "--out", str(shared_tmp / "bad")]) == 2
    comm.barrier()
    assert (out / "cells.csv").is_file() and not (shared_tmp / "bad").exists()
