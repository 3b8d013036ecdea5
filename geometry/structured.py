"""The structured rectangle: dolfinx's builtin triangulation with the four sides and one region tagged."""

from __future__ import annotations

import numpy as np

from geometry.domain import Domain

import dolfinx_solver  # bootstrap: before dolfinx

import dolfinx
from mpi4py import MPI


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
