"""A mesh with named tags, and the factory that builds one from a scene's [geometry] table."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech.errors import EpimechError

import dolfinx_solver  # noqa: F401  (before dolfinx)

import dolfinx
from mpi4py import MPI


class GeometryError(EpimechError, ValueError):
    """A geometry that cannot be built, or a tag name that does not exist."""


@dataclass
class Domain:
    """A DOLFINx mesh with facet/cell tags addressed by name (gmsh physical-group names)."""

    mesh: dolfinx.mesh.Mesh
    facet_tags: dolfinx.mesh.MeshTags | None = None
    cell_tags: dolfinx.mesh.MeshTags | None = None
    boundaries: dict[str, int] = field(default_factory=dict)  # name -> facet tag value
    regions: dict[str, int] = field(default_factory=dict)  # name -> cell tag value
    info: dict[str, Any] = field(default_factory=dict)

    def boundary_id(self, name: str) -> int:
        if name not in self.boundaries:
            raise GeometryError(f"no boundary named '{name}' in this mesh (boundaries: {sorted(self.boundaries)})")
        return self.boundaries[name]

    def boundary_facets(self, name: str) -> np.ndarray:
        """Local indices of the facets of boundary ``name``."""
        assert self.facet_tags is not None
        return self.facet_tags.find(self.boundary_id(name))

    def region_cells(self, name: str) -> np.ndarray:
        """Local indices (owned and ghost) of the cells of region ``name``."""
        tag = self.region_id(name)
        return self.cell_tags.find(tag) if self.cell_tags is not None else np.zeros(0, dtype=np.int32)

    def region_id(self, name: str) -> int:
        if name not in self.regions:
            raise GeometryError(f"no region named '{name}' in this mesh (regions: {sorted(self.regions)})")
        return self.regions[name]


def rectangle(comm: MPI.Comm, length: float, height: float, nx: int, ny: int, diagonal: str = "crossed") -> Domain:
    """[0, length] x [0, height], structured triangles; boundaries left, right, bottom, top."""
    diag = {
        "left": dolfinx.mesh.DiagonalType.left,
        "right": dolfinx.mesh.DiagonalType.right,
        "crossed": dolfinx.mesh.DiagonalType.crossed,
    }[diagonal]
    mesh = dolfinx.mesh.create_rectangle(
        comm, [[0.0, 0.0], [length, height]], [nx, ny], dolfinx.mesh.CellType.triangle, diagonal=diag
    )
    names = {"left": 1, "right": 2, "bottom": 3, "top": 4}
    tol = 1e-10 * max(length, height)
    where = {
        "left": lambda x: np.isclose(x[0], 0.0, atol=tol),
        "right": lambda x: np.isclose(x[0], length, atol=tol),
        "bottom": lambda x: np.isclose(x[1], 0.0, atol=tol),
        "top": lambda x: np.isclose(x[1], height, atol=tol),
    }
    fdim = mesh.topology.dim - 1
    facets, values = [], []
    for name, marker in where.items():
        f = dolfinx.mesh.locate_entities_boundary(mesh, fdim, marker)
        facets.append(f)
        values.append(np.full(len(f), names[name], dtype=np.int32))
    f = np.concatenate(facets)
    v = np.concatenate(values)
    # corner facets never belong to two sides (a facet lies on one side), so no duplicates
    order = np.argsort(f)
    tags = dolfinx.mesh.meshtags(mesh, fdim, f[order], v[order])
    tdim = mesh.topology.dim
    im = mesh.topology.index_map(tdim)
    cells = np.arange(im.size_local + im.num_ghosts, dtype=np.int32)
    ctags = dolfinx.mesh.meshtags(mesh, tdim, cells, np.ones(len(cells), dtype=np.int32))
    tags.name, ctags.name = "boundaries", "regions"
    return Domain(
        mesh,
        tags,
        ctags,
        names,
        {"tissue": 1},
        {"shape": "rectangle", "mesher": "structured", "length": length, "height": height, "nx": nx, "ny": ny},
    )


def build_domain(geometry: Mapping[str, Any], comm: MPI.Comm = MPI.COMM_WORLD, base_dir: Path | None = None) -> Domain:
    """The domain a scene's [geometry] table describes (a relative ``file`` is read from ``base_dir``)."""
    from .gmsh_shapes import GMSH_SHAPES, MeshSize, generate_shape, load_msh

    g = geometry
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
