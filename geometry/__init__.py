"""Computational domains: meshes with named boundary (facet) and region (cell) tags."""

from .domain import Domain, GeometryError, build_domain

__all__ = ["Domain", "GeometryError", "build_domain"]
