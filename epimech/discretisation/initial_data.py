"""Initial shape tensor from a file of point samples (e.g. from segmented images of a tissue).

File format (HDF5, docs/geometry.md), version 1:

- dataset ``points``: (n, 2) float, sample positions in mesh units (the initial configuration);
- dataset ``M``: (n, 3) float, (Mxx, Mxy, Myy) at each point (or (n, 2, 2) symmetric tensors), in
  squared mesh units (cell area = pi sqrt(det M));
- optional attribute ``format = "epimech-shape-samples"``.

An XDMF file with a nodal (P1) field named ``M`` is read too: the tensor field (9 components: a 3x3
tensor as in fields.xdmf, or a 2x2 one padded as DOLFINx writes it; 4; or 3 = (Mxx, Mxy, Myy)) at
the last time it holds, its mesh
nodes being the sample points; e.g. ``fields.xdmf`` of an earlier run (a restart from its final
shapes, on its final configuration).

The samples are interpolated linearly on their Delaunay triangulation (scipy), so a field that is
linear in x is reproduced exactly and the interpolant of SPD samples is SPD (a convex combination);
points outside the samples' convex hull take the nearest sample.
"""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.diagnostics import positive_definite_rows
from epimech.errors import EpimechError

import dolfinx
from mpi4py import MPI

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


def _xdmf_shape_samples(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points, M) of the last nodal field 'M' in an XDMF file (the mesh nodes and their values)."""
    import xml.etree.ElementTree as ET

    def h5_data(item: ET.Element | None) -> np.ndarray:
        if item is None:
            raise InitialShapeError(f"XDMF file '{path}': field 'M' or its geometry has no DataItem")
        fname, _, dset = (item.text or "").strip().partition(":")
        with h5py.File(path.parent / fname, "r") as f:
            return np.asarray(f[dset][...], dtype=float)

    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise InitialShapeError(f"initial shape file '{path}' is not a readable XDMF file: {e}") from None
    domain = root.find("Domain")
    meshes = [
        g
        for g in (domain if domain is not None else [])
        if g.tag == "Grid" and g.get("GridType", "Uniform") == "Uniform"
    ]
    holders = [g for g in root.iter("Grid") if g.find("Attribute[@Name='M']") is not None]
    if not holders:
        raise InitialShapeError(f"XDMF file '{path}' has no field named 'M'")
    g = holders[-1]
    attr = g.find("Attribute[@Name='M']")
    assert attr is not None  # g is one of the holders of this attribute
    if attr.get("Center", "Node") != "Node":
        raise InitialShapeError(f"XDMF file '{path}': field 'M' is not nodal (write a P1 field)")
    geom = g.find("Geometry")
    if geom is None:  # DOLFINx points to the mesh's grid with an xi:include, by name or by position
        inc = next((e for e in g if e.tag.endswith("include")), None)
        ptr = inc.get("xpointer", "") if inc is not None else ""
        if (m := re.search(r"Grid\[@Name='([^']*)'\]", ptr)) is not None:
            mesh = next((x for x in meshes if x.get("Name") == m.group(1)), None)
        elif (m := re.search(r"Grid\[@GridType='Uniform'\]\[(\d+)\]", ptr)) is not None:
            k = int(m.group(1)) - 1
            mesh = meshes[k] if k < len(meshes) else None
        else:
            mesh = None
        geom = mesh.find("Geometry") if mesh is not None else None
    if geom is None:
        raise InitialShapeError(f"XDMF file '{path}': cannot find the geometry of field 'M'")
    pts, vals = h5_data(geom.find("DataItem")), h5_data(attr.find("DataItem"))
    # 9 components: a 3x3 tensor (epimech's fields.xdmf: m11 at 4), or a 2x2 one as DOLFINx pads it
    # (m00, m01, m10, m11, 0, ...; m11 at 3); M is SPD, so m11 > 0 tells them apart
    padded = vals.ndim == 2 and vals.shape[1] == 9 and not np.all(vals[:, 4] > 0)
    comps = {9: [0, 1, 3] if padded else [0, 1, 4], 4: [0, 1, 3], 3: [0, 1, 2]}
    if vals.ndim != 2 or vals.shape[1] not in comps or len(vals) != len(pts):
        raise InitialShapeError(
            f"XDMF file '{path}': field 'M' has shape {vals.shape}; expected one "
            f"symmetric 2x2 tensor per node ({len(pts)} nodes)"
        )
    return pts[:, :2], vals[:, comps[vals.shape[1]]]


def read_shape_samples(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 2), M (n, 3)) from a shape-sample file (HDF5, or XDMF with a nodal field M),
    checked (finite, SPD)."""
    path = Path(path)
    if not path.is_file():
        raise InitialShapeError(f"initial shape file '{path}' does not exist")
    if path.suffix.lower() == ".xdmf":
        return _check_samples(path, *_xdmf_shape_samples(path))
    try:
        with h5py.File(path, "r") as f:
            missing = [k for k in ("points", "M") if k not in f]
            if missing:
                raise InitialShapeError(
                    f"initial shape file '{path}' lacks dataset(s) {missing} "
                    "(expected points (n, 2) and M (n, 3) = Mxx, Mxy, Myy)"
                )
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
    return _check_samples(path, pts, M)


def _check_samples(path: Path, pts: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(pts)
    if n < 1 or not (np.all(np.isfinite(pts)) and np.all(np.isfinite(M))):
        raise InitialShapeError(f"'{path}': no samples, or NaN/Inf in points or M")
    bad = np.flatnonzero(~positive_definite_rows(M))
    if len(bad):
        i = bad[0]
        raise InitialShapeError(
            f"'{path}': M is not positive definite at {len(bad)} sample(s), first at "
            f"point {pts[i, :2].tolist()}: M = {M[i].tolist()}"
        )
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
