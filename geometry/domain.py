"""A mesh with named boundary (facet) and region (cell) tags, and the geometry error."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epimech.errors import EpimechError

import dolfinx_solver  # bootstrap: before dolfinx

import dolfinx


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
