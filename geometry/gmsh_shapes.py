"""Parametric gmsh domains and ``.msh`` files as :class:`Domain` s with named tags.

Every generator builds a 2D gmsh model on rank 0 of ``comm`` whose physical groups carry names
(curves: boundaries, surfaces: regions); :func:`model_to_domain` turns it into a distributed
DOLFINx mesh (``dolfinx.io.gmsh.model_to_mesh``) whose facet and cell tags are addressed by those
names. Mesh size: ``mesh_size`` everywhere, ``refine_size`` within ``refine_distance`` of the
boundaries listed in ``refine`` (growing linearly back to ``mesh_size`` over another
``refine_distance``).

Shapes (x is the proximal-distal axis of the wing):

- ``rectangle`` / ``channel``: [0, length] x [0, height]; boundaries left, right, bottom, top;
  region tissue. (``channel`` is the same domain, meant long, for Couette shear: walls bottom/top,
  ends left/right.)
- ``ellipse``: axes length x height centred at the origin (``disk``: radius); boundary ``boundary``;
  region tissue.
- ``wing``: a hinge [-hinge_length, 0] x [-hinge_width/2, hinge_width/2] joined to a blade of
  length ``length`` and width ``height`` whose distal end is a half-ellipse of length
  ``tip_length``; boundaries hinge_end (x = -hinge_length), distal (the rounded tip), anterior
  (y > 0 side, hinge and blade), posterior (y < 0 side); regions hinge, blade.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from geometry.domain import Domain, GeometryError

import dolfinx_solver  # bootstrap: before dolfinx

import dolfinx
import dolfinx.io.gmsh
from mpi4py import MPI

GMSH_SHAPES = ("rectangle", "channel", "ellipse", "disk", "wing")


@dataclass(frozen=True)
class MeshSize:
    """Target element size, and a finer size near named boundaries."""

    size: float
    refine: tuple[str, ...] = ()
    refine_size: float | None = None
    refine_distance: float | None = None


@dataclass
class _Shape:
    """What a builder made: physical curves and surfaces by name (gmsh entity tags)."""

    curves: dict[str, list[int]] = field(default_factory=dict)
    surfaces: dict[str, list[int]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


@contextlib.contextmanager
def gmsh_session(name: str) -> Iterator[Any]:
    """gmsh initialised quietly with a fresh model ``name``; finalised afterwards if we started it."""
    import gmsh

    started = not gmsh.isInitialized()
    if started:
        gmsh.initialize(interruptible=False)
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        gmsh.model.remove()
        if started:
            gmsh.finalize()


# --- builders (rank 0, inside a gmsh session) ------------------------------------------------
def _polygon(geo: Any, pts: Sequence[tuple[float, float]]) -> list[int]:
    return [geo.addPoint(x, y, 0.0) for x, y in pts]


def _build_rectangle(gmsh: Any, length: float, height: float) -> _Shape:
    geo = gmsh.model.geo
    p = _polygon(geo, [(0, 0), (length, 0), (length, height), (0, height)])
    lines = {
        "bottom": geo.addLine(p[0], p[1]),
        "right": geo.addLine(p[1], p[2]),
        "top": geo.addLine(p[2], p[3]),
        "left": geo.addLine(p[3], p[0]),
    }
    loop = geo.addCurveLoop([lines["bottom"], lines["right"], lines["top"], lines["left"]])
    s = geo.addPlaneSurface([loop])
    return _Shape({k: [v] for k, v in lines.items()}, {"tissue": [s]})


def _build_ellipse(gmsh: Any, a: float, b: float) -> _Shape:
    """Semi-axes a (x), b (y); four quarter arcs (gmsh arcs must be < pi)."""
    geo = gmsh.model.geo
    c = geo.addPoint(0, 0, 0)
    p = _polygon(geo, [(a, 0), (0, b), (-a, 0), (0, -b)])
    major = [p[0], p[0], p[2], p[2]] if a >= b else [p[1], p[1], p[3], p[3]]
    arcs = [geo.addEllipseArc(p[i], c, major[i], p[(i + 1) % 4]) for i in range(4)]
    loop = geo.addCurveLoop(arcs)
    s = geo.addPlaneSurface([loop])
    return _Shape({"boundary": arcs}, {"tissue": [s]})


def wing_half_width(x: np.ndarray, length: float, height: float, hinge_width: float, tip_length: float) -> np.ndarray:
    """Half width of the blade at 0 <= x <= length: smooth (C1) widening from the hinge, then the tip."""
    x = np.asarray(x, dtype=float)
    xt = length - tip_length
    s = np.clip(x / xt, 0.0, 1.0)
    w = 0.5 * hinge_width + 0.5 * (height - hinge_width) * (3 * s**2 - 2 * s**3)
    tip = x > xt
    w[tip] = 0.5 * height * np.sqrt(np.clip(1.0 - ((x[tip] - xt) / tip_length) ** 2, 0.0, 1.0))
    return w


def _build_wing(
    gmsh: Any,
    length: float,
    height: float,
    hinge_length: float,
    hinge_width: float,
    tip_length: float,
    samples: int = 12,
) -> _Shape:
    geo = gmsh.model.geo
    hl, hw, W, xt = hinge_length, 0.5 * hinge_width, 0.5 * height, length - tip_length
    h0, h1, j1, j0 = _polygon(geo, [(-hl, -hw), (-hl, hw), (0, hw), (0, -hw)])
    # blade margins: splines through the smooth half-width profile, from the junction to the tip
    xs = np.linspace(0.0, xt, samples + 1)[1:-1]
    ys = wing_half_width(xs, length, height, hinge_width, tip_length)
    ta, tp, tip, ctr = _polygon(geo, [(xt, W), (xt, -W), (length, 0.0), (xt, 0.0)])
    inner_a = _polygon(geo, list(zip(xs, ys, strict=True)))
    inner_p = _polygon(geo, list(zip(xs, -ys, strict=True)))
    ant_blade = geo.addSpline([j1, *inner_a, ta])
    post_blade = geo.addSpline([tp, *reversed(inner_p), j0])
    major = tip if tip_length >= W else ta
    d1 = geo.addEllipseArc(ta, ctr, major, tip)
    d2 = geo.addEllipseArc(tip, ctr, major, tp)
    hinge_end = geo.addLine(h0, h1)
    hinge_ant = geo.addLine(h1, j1)
    hinge_post = geo.addLine(j0, h0)
    junction = geo.addLine(j1, j0)
    hinge = geo.addPlaneSurface([geo.addCurveLoop([hinge_end, hinge_ant, junction, hinge_post])])
    blade = geo.addPlaneSurface([geo.addCurveLoop([-junction, ant_blade, d1, d2, post_blade])])
    curves = {
        "hinge_end": [hinge_end],
        "distal": [d1, d2],
        "anterior": [hinge_ant, ant_blade],
        "posterior": [hinge_post, post_blade],
    }
    return _Shape(
        curves,
        {"hinge": [hinge], "blade": [blade]},
        {"hinge_length": hl, "hinge_width": hinge_width, "tip_length": tip_length},
    )


def _apply_mesh_size(gmsh: Any, shape: _Shape, ms: MeshSize) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", ms.size)
    gmsh.option.setNumber("Mesh.MeshSizeMin", min(ms.size, ms.refine_size or ms.size))
    if not ms.refine:
        return
    unknown = [b for b in ms.refine if b not in shape.curves]
    if unknown:
        raise GeometryError(f"geometry.refine names unknown boundaries {unknown} (boundaries: {sorted(shape.curves)})")
    hmin = ms.refine_size or 0.25 * ms.size
    dist = ms.refine_distance or 4.0 * hmin
    f = gmsh.model.mesh.field
    d = f.add("Distance")
    f.setNumbers(d, "CurvesList", [c for b in ms.refine for c in shape.curves[b]])
    f.setNumber(d, "Sampling", 200)
    th = f.add("Threshold")
    f.setNumber(th, "InField", d)
    f.setNumber(th, "SizeMin", hmin)
    f.setNumber(th, "SizeMax", ms.size)
    f.setNumber(th, "DistMin", dist)
    f.setNumber(th, "DistMax", 2.0 * dist)
    f.setAsBackgroundMesh(th)
    for opt in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints", "Mesh.MeshSizeFromCurvature"):
        gmsh.option.setNumber(opt, 0)


def _name_groups(gmsh: Any, shape: _Shape) -> None:
    for i, (name, tags) in enumerate(shape.curves.items(), start=1):
        gmsh.model.addPhysicalGroup(1, tags, i, name)
    for i, (name, tags) in enumerate(shape.surfaces.items(), start=1):
        gmsh.model.addPhysicalGroup(2, tags, i, name)


def model_to_domain(gmsh: Any | None, comm: MPI.Comm, info: Mapping[str, Any] | None = None, rank: int = 0) -> Domain:
    """The gmsh model (current model on ``rank``) as a distributed Domain with named tags."""
    model = gmsh.model if gmsh is not None else None
    data = dolfinx.io.gmsh.model_to_mesh(model, comm, rank, gdim=2)
    boundaries = {n: g.tag for n, g in data.physical_groups.items() if g.dim == 1}
    regions = {n: g.tag for n, g in data.physical_groups.items() if g.dim == 2}
    if data.facet_tags is not None:
        data.facet_tags.name = "boundaries"
    if data.cell_tags is not None:
        data.cell_tags.name = "regions"
    return Domain(data.mesh, data.facet_tags, data.cell_tags, boundaries, regions, dict(info or {}))


def _generate(
    comm: MPI.Comm, name: str, build: Callable[[Any], _Shape], ms: MeshSize, info: Mapping[str, Any]
) -> Domain:
    """Run ``build`` + meshing on rank 0 (errors are broadcast), then distribute the mesh."""
    if ms.size <= 0 or (ms.refine_size is not None and ms.refine_size <= 0):
        raise GeometryError("geometry.mesh_size and geometry.refine_size must be > 0")
    if comm.rank != 0:
        err = comm.bcast(None, root=0)
        if err:
            raise GeometryError(err)
        return model_to_domain(None, comm, info)
    with gmsh_session(name) as gmsh:
        err = None
        try:
            shape = build(gmsh)
            gmsh.model.geo.synchronize()
            _name_groups(gmsh, shape)
            _apply_mesh_size(gmsh, shape, ms)
            gmsh.model.mesh.generate(2)
        except GeometryError as e:
            err = str(e)
        except Exception as e:  # noqa: BLE001 - gmsh raises plain Exceptions
            err = f"gmsh could not build the '{name}' domain: {e}"
        comm.bcast(err, root=0)
        if err:
            raise GeometryError(err)
        return model_to_domain(gmsh, comm, {**info, **shape.info})


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise GeometryError(msg)


def generate_shape(
    comm: MPI.Comm,
    shape: str,
    *,
    length: float = 1.0,
    height: float = 1.0,
    radius: float = 0.5,
    hinge_length: float = 0.25,
    hinge_width: float = 0.3,
    tip_length: float = 0.3,
    mesh: MeshSize | None = None,
) -> Domain:
    """A gmsh domain by name (see the module docstring for shapes, boundaries and regions)."""
    ms = mesh or MeshSize(0.05 * max(length, height))
    info: dict[str, Any] = {"shape": shape, "mesher": "gmsh", "mesh_size": ms.size, "refine": list(ms.refine)}
    if shape in ("rectangle", "channel"):
        info.update(length=length, height=height)
        return _generate(comm, shape, lambda g: _build_rectangle(g, length, height), ms, info)
    if shape in ("ellipse", "disk"):
        a, b = (radius, radius) if shape == "disk" else (0.5 * length, 0.5 * height)
        info.update(semi_axes=[a, b])
        return _generate(comm, shape, lambda g: _build_ellipse(g, a, b), ms, info)
    if shape == "wing":
        _check(0 < hinge_width < height, "geometry.hinge_width must be in (0, height)")
        _check(0 < tip_length < length, "geometry.tip_length must be in (0, length)")
        _check(hinge_length > 0, "geometry.hinge_length must be > 0")
        info.update(length=length, height=height)
        return _generate(
            comm, shape, lambda g: _build_wing(g, length, height, hinge_length, hinge_width, tip_length), ms, info
        )
    raise GeometryError(f"geometry.shape = {shape!r}: gmsh shapes are {list(GMSH_SHAPES)}")


# --- user .msh files ----------------------------------------------------------------------------
def _check_msh_groups(gmsh: Any, path: Path) -> None:
    """Physical groups must exist, and name every surface; unnamed groups get 'boundary<tag>'/'region<tag>'."""
    groups = gmsh.model.getPhysicalGroups()
    if not groups:
        raise GeometryError(
            f"mesh file '{path}' has no physical groups: tag the surfaces (regions) and the "
            "boundary curves with named physical groups in gmsh (Physical Surface/Curve)"
        )
    dims = {d for d, _ in gmsh.model.getEntities()}
    if 3 in dims:
        raise GeometryError(f"mesh file '{path}' is 3D; epimech needs a 2D (planar) mesh")
    if not any(d == 2 for d, _ in groups):
        raise GeometryError(
            f"mesh file '{path}' has no 2D physical group: tag its surface(s) with a "
            "Physical Surface (a region name), not only its curves"
        )
    surfaces = {t for d, t in gmsh.model.getEntities(2)}
    tagged = {e for d, t in groups if d == 2 for e in gmsh.model.getEntitiesForPhysicalGroup(d, t)}
    if surfaces - tagged:
        raise GeometryError(
            f"mesh file '{path}': surfaces {sorted(surfaces - tagged)} belong to no physical "
            "group; every surface must be in exactly one region"
        )
    for d, t in groups:
        if not gmsh.model.getPhysicalName(d, t):
            gmsh.model.setPhysicalName(d, t, f"{'boundary' if d == 1 else 'region'}{t}")


def load_msh(path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD) -> Domain:
    """A gmsh ``.msh`` file with physical groups as a Domain (read on rank 0, distributed)."""
    path = Path(path)
    info = {"shape": "file", "file": str(path)}
    if comm.rank != 0:
        err = comm.bcast(None, root=0)
        if err:
            raise GeometryError(err)
        return model_to_domain(None, comm, info)
    err = None
    if not path.is_file():
        err = f"mesh file '{path}' does not exist"
    with gmsh_session("file") as gmsh:
        if err is None:
            try:
                gmsh.merge(str(path))
                _check_msh_groups(gmsh, path)
            except GeometryError as e:
                err = str(e)
            except Exception as e:  # noqa: BLE001
                err = f"gmsh cannot read mesh file '{path}': {e}"
        comm.bcast(err, root=0)
        if err:
            raise GeometryError(err)
        return model_to_domain(gmsh, comm, info)
