"""Initial shape tensor from a file of point samples (e.g. from segmented images of a tissue).

File format (HDF5, docs/geometry.md), version 1:

- dataset ``points``: (n, 2) float, sample positions in mesh units (the initial configuration);
- dataset ``M``: (n, 3) float, (Mxx, Mxy, Myy) at each point (or (n, 2, 2) symmetric tensors), in
  squared mesh units (cell area = pi sqrt(det M));
- optional attribute ``format = "epimech-shape-samples"``.

The samples are interpolated linearly on their Delaunay triangulation (scipy), so a field that is
linear in x is reproduced exactly and the interpolant of SPD samples is SPD (a convex combination);
points outside the samples' convex hull take the nearest sample.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from . import _dolfinx  # noqa: F401
import dolfinx
from mpi4py import MPI

from .errors import EpimechError

FORMAT = "epimech-shape-samples"


class InitialShapeError(EpimechError, ValueError):
    """A shape-sample file that cannot be used; the message names the file and the problem."""


def write_shape_samples(path: str | Path, points: np.ndarray, M: np.ndarray) -> None:
    """Write samples (points (n, 2), M (n, 3) as Mxx, Mxy, Myy) in the documented format."""
    points = np.asarray(points, dtype=float)[:, :2]
    M = np.asarray(M, dtype=float).reshape(len(points), -1)
    if M.shape[1] == 4:
        M = M[:, [0, 1, 3]]
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = 1
        f.create_dataset("points", data=points)
        f.create_dataset("M", data=M)


def read_shape_samples(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 2), M (n, 3)) from a shape-sample file, checked (finite, SPD, enough points)."""
    path = Path(path)
    if not path.is_file():
        raise InitialShapeError(f"initial shape file '{path}' does not exist")
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in ("points", "M") if k not in f]
            if missing:
                raise InitialShapeError(f"initial shape file '{path}' lacks dataset(s) {missing} "
                                        "(expected points (n, 2) and M (n, 3) = Mxx, Mxy, Myy)")
            pts = np.asarray(f["points"][...], dtype=float)
            M = np.asarray(f["M"][...], dtype=float)
    except OSError as e:
        raise InitialShapeError(f"initial shape file '{path}' is not a readable HDF5 file: {e}") from None
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise InitialShapeError(f"'{path}': points has shape {pts.shape}, expected (n, 2)")
    n = len(pts)
    if M.shape == (n, 2, 2):
        M = np.stack([M[:, 0, 0], 0.5 * (M[:, 0, 1] + M[:, 1, 0]), M[:, 1, 1]], axis=1)
    if M.shape != (n, 3):
        raise InitialShapeError(f"'{path}': M has shape {M.shape}, expected ({n}, 3) or ({n}, 2, 2)")
    if n < 1 or not (np.all(np.isfinite(pts)) and np.all(np.isfinite(M))):
        raise InitialShapeError(f"'{path}': no samples, or NaN/Inf in points or M")
    det = M[:, 0] * M[:, 2] - M[:, 1] ** 2
    bad = np.flatnonzero((M[:, 0] <= 0) | (det <= 0))
    if len(bad):
        i = bad[0]
        raise InitialShapeError(f"'{path}': M is not positive definite at {len(bad)} sample(s), first at "
                                f"point {pts[i, :2].tolist()}: M = {M[i].tolist()}")
    return pts[:, :2], M


class SampledShape:
    """The interpolant of shape samples, callable as a DOLFINx interpolation function x (3, m) -> (3, m)."""

    def __init__(self, points: np.ndarray, M: np.ndarray) -> None:
        from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

        self.points, self.M = points, M
        self.nearest = NearestNDInterpolator(points, M)
        try:
            self.linear = LinearNDInterpolator(points, M) if len(points) >= 3 else None
        except Exception:  # noqa: BLE001 - degenerate (collinear) samples: nearest only
            self.linear = None

    def __call__(self, x: np.ndarray) -> np.ndarray:
        pts = x[:2].T
        out = np.full((len(pts), 3), np.nan)
        if self.linear is not None and len(pts):
            out = self.linear(pts)
        miss = ~np.all(np.isfinite(out), axis=1)
        if miss.any():
            out[miss] = self.nearest(pts[miss])
        return out.T


def shape_from_file(path: str | Path) -> SampledShape:
    return SampledShape(*read_shape_samples(path))


def gather_shape_samples(M: dolfinx.fem.Function) -> tuple[np.ndarray, np.ndarray] | None:
    """(points, M) at the owned nodes of a (Mxx, Mxy, Myy) function, gathered on rank 0 (None elsewhere)."""
    V = M.function_space
    nloc = V.dofmap.index_map.size_local
    pts = V.tabulate_dof_coordinates()[:nloc, :2]
    vals = M.x.array.reshape(-1, 3)[:nloc]
    comm: MPI.Comm = V.mesh.comm
    allp, allv = comm.gather(pts, root=0), comm.gather(vals, root=0)
    if comm.rank != 0:
        return None
    return np.concatenate(allp), np.concatenate(allv)
