"""Computational domains: meshes with named boundary (facet) and region (cell) tags.

``domain`` (the :class:`Domain` type) <- ``structured``, ``gmsh_shapes`` <- ``build`` (:func:`build_domain`):
the dependencies go one way.
"""

from geometry.build import build_domain
from geometry.domain import Domain, GeometryError
from geometry.gmsh_shapes import GMSH_SHAPES, MeshSize, generate_shape, load_msh
from geometry.structured import rectangle

__all__ = [
    "GMSH_SHAPES",
    "Domain",
    "GeometryError",
    "MeshSize",
    "build_domain",
    "generate_shape",
    "load_msh",
    "rectangle",
]
