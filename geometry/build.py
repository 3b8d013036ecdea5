"""The domain a scene's ``[geometry]`` table describes: the structured rectangle, a gmsh shape or a file."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from geometry.domain import Domain, GeometryError
from geometry.gmsh_shapes import GMSH_SHAPES, MeshSize, generate_shape, load_msh
from geometry.structured import rectangle

import dolfinx_solver  # bootstrap: before mpi4py

from mpi4py import MPI


def _as_table(geometry: Mapping[str, Any] | Any) -> Mapping[str, Any]:
    """The [geometry] table as a mapping: a dict, or a scene's typed section (a dataclass whose fields
    are the table's keys)."""
    if isinstance(geometry, Mapping):
        return geometry
    if dataclasses.is_dataclass(geometry) and not isinstance(geometry, type):
        return dataclasses.asdict(geometry)
    raise TypeError(f"a [geometry] table is a mapping or a dataclass, not {type(geometry).__name__}")


def build_domain(
    geometry: Mapping[str, Any] | Any, comm: MPI.Comm = MPI.COMM_WORLD, base_dir: Path | None = None
) -> Domain:
    """The domain a scene's [geometry] table describes (a relative ``file`` is read from ``base_dir``)."""
    g = _as_table(geometry)
    shape = g["shape"]
    mesher = g.get("mesher", "auto")
    if shape == "file":
        if not g.get("file"):
            raise GeometryError("geometry.shape = 'file' needs geometry.file (a gmsh .msh with physical groups)")
        path = Path(g["file"])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        return load_msh(path, comm)
    if shape == "rectangle" and mesher in ("auto", "structured"):
        return rectangle(comm, g["length"], g["height"], g["nx"], g["ny"], g["diagonal"])
    if mesher == "structured":
        raise GeometryError(f"geometry.mesher = 'structured' exists for shape 'rectangle' only, not {shape!r}")
    if shape not in GMSH_SHAPES:
        raise GeometryError(f"geometry.shape = {shape!r} is not known")
    extent = 2.0 * g.get("radius", 0.5) if shape == "disk" else max(g["length"], g["height"])
    h = g.get("mesh_size") or extent / 20.0
    ms = MeshSize(h, tuple(g.get("refine", ())), g.get("refine_size") or None, g.get("refine_distance") or None)
    keys = ("length", "height", "radius", "hinge_length", "hinge_width", "tip_length")
    return generate_shape(comm, shape, mesh=ms, **{k: g[k] for k in keys if k in g})
