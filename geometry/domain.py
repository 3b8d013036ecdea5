"""A mesh with named tags, and the factory that builds one from a scene's [geometry] table."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import dolfinx_solver  # noqa: F401  (before dolfinx)
import dolfinx
from mpi4py import MPI

from epimech.errors import EpimechError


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

    def region_id(self, name: str) -> int:
        if name not in self.regions:
            raise GeometryError(f"no region named '{name}' in this mesh (regions: {sorted(self.regions)})")
        return self.regions[name]


def rectangle(comm: MPI.Comm, length: float, height: float, nx: int, ny: int,
              diagonal: str = "crossed") -> Domain:
    """[0, length] x [0, height], structured triangles; boundaries left, right, bottom, top."""
    diag = {"left": dolfinx.mesh.DiagonalType.left, "right": dolfinx.mesh.DiagonalType.right,
            "crossed": dolfinx.mesh.DiagonalType.crossed}[diagonal]
    mesh = dolfinx.mesh.create_rectangle(comm, [[0.0, 0.0], [length, height]], [nx, ny],
                                         dolfinx.mesh.CellType.triangle, diagonal=diag)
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
    return Domain(mesh, tags, None, names, {}, {"shape": "rectangle", "length": length, "height": height,
                                               "nx": nx, "ny": ny})


def build_domain(geometry: Mapping[str, Any], comm: MPI.Comm = MPI.COMM_WORLD) -> Domain:
    """The domain a scene's [geometry] table describes."""
    shape = geometry["shape"]
    if shape == "rectangle":
        return rectangle(comm, geometry["length"], geometry["height"], geometry["nx"], geometry["ny"],
                         geometry["diagonal"])
    raise GeometryError(f"geometry.shape = {shape!r} is not known")
