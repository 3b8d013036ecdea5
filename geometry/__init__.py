"""Computational domains: meshes with named boundary (facet) and region (cell) tags."""

from .domain import Domain, GeometryError, build_domain, rectangle
from .gmsh_shapes import GMSH_SHAPES, MeshSize, generate_shape, load_msh

__all__ = [
    "Domain",
    "GeometryError",
    "build_domain",
    "rectangle",
    "GMSH_SHAPES",
    "MeshSize",
    "generate_shape",
    "load_msh",
]
