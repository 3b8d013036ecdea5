"""Geometry: gmsh generators and .msh files give named tags with the right measures; clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import quad

from epimech.plotting import tag_summary
from epimech.scene.schema import load_scene
from geometry import GeometryError, MeshSize, build_domain, generate_shape, load_msh
from geometry.gmsh_shapes import gmsh_session, wing_half_width

import dolfinx_solver  # bootstrap: before dolfinx, petsc4py, mpi4py

import dolfinx
from mpi4py import MPI

COMM = MPI.COMM_WORLD

WING = dict(length=4.0, height=2.0, hinge_length=1.0, hinge_width=0.8, tip_length=1.0)


def _cell_size_near(domain, boundary: str) -> float:
    """Largest edge length of the cells that touch ``boundary`` (reduced over ranks)."""
    mesh = domain.mesh
    mesh.topology.create_connectivity(1, 2)
    f2c = mesh.topology.connectivity(1, 2)
    cells = np.unique(np.concatenate([f2c.links(f) for f in domain.boundary_facets(boundary)] or [[]])).astype(np.int32)
    x = mesh.geometry.x[:, :2]
    h = 0.0
    for c in cells:
        p = x[mesh.geometry.dofmaps[0][c][:3]]
        h = max(h, max(np.linalg.norm(p[i] - p[(i + 1) % 3]) for i in range(3)))
    return COMM.allreduce(h, op=MPI.MAX)


@pytest.mark.mpi
def test_rectangle_and_channel_tags_and_measures():
    for shape in ("rectangle", "channel"):
        d = generate_shape(COMM, shape, length=3.0, height=0.5, mesh=MeshSize(0.1))
        assert set(d.boundaries) == {"left", "right", "bottom", "top"} and set(d.regions) == {"tissue"}
        s = tag_summary(d)
        assert s["regions"]["tissue"] == pytest.approx(1.5, rel=1e-12)
        assert s["boundaries"]["bottom"] == pytest.approx(3.0, rel=1e-12)
        assert s["boundaries"]["left"] == pytest.approx(0.5, rel=1e-12)


@pytest.mark.mpi
def test_ellipse_and_disk_area_converge_to_pi_ab():
    errs = []
    for h in (0.2, 0.1):
        d = generate_shape(COMM, "ellipse", length=2.0, height=1.0, mesh=MeshSize(h))
        assert set(d.boundaries) == {"boundary"} and set(d.regions) == {"tissue"}
        errs.append(abs(tag_summary(d)["regions"]["tissue"] - math.pi * 1.0 * 0.5))
    assert errs[1] < errs[0] / 3  # inscribed polygon: O(h^2)
    disk = generate_shape(COMM, "disk", radius=0.5, mesh=MeshSize(0.05))
    assert tag_summary(disk)["boundaries"]["boundary"] == pytest.approx(math.pi, rel=2e-3)


@pytest.mark.mpi
def test_wing_regions_boundaries_and_area():
    d = generate_shape(COMM, "wing", mesh=MeshSize(0.1), **WING)
    assert set(d.regions) == {"hinge", "blade"}
    assert set(d.boundaries) == {"hinge_end", "distal", "anterior", "posterior"}
    s = tag_summary(d)
    assert s["regions"]["hinge"] == pytest.approx(1.0 * 0.8, rel=1e-12)
    blade = 2 * quad(lambda x: float(wing_half_width(np.array([x]), 4.0, 2.0, 0.8, 1.0)[0]), 0, 4, limit=200)[0]
    assert s["regions"]["blade"] == pytest.approx(blade, rel=3e-3)
    assert s["boundaries"]["hinge_end"] == pytest.approx(0.8, rel=1e-12)
    assert s["boundaries"]["anterior"] == pytest.approx(s["boundaries"]["posterior"], rel=1e-9)
    # the distal margin is the half-ellipse tip with semi-axes 1 and 1: a half circle
    assert s["boundaries"]["distal"] == pytest.approx(math.pi, rel=2e-3)
    # every cell in exactly one region
    n_cells = d.mesh.topology.index_map(2).size_local
    tagged = np.concatenate([d.region_cells(r) for r in d.regions])
    tagged = tagged[tagged < n_cells]
    assert COMM.allreduce(len(tagged)) == d.mesh.topology.index_map(2).size_global
    assert COMM.allreduce(len(np.unique(tagged))) == d.mesh.topology.index_map(2).size_global


@pytest.mark.mpi
def test_refinement_near_named_boundary():
    coarse = generate_shape(COMM, "wing", mesh=MeshSize(0.25), **WING)
    fine = generate_shape(COMM, "wing", mesh=MeshSize(0.25, ("hinge_end",), 0.04, 0.2), **WING)
    assert _cell_size_near(coarse, "hinge_end") > 0.15
    assert _cell_size_near(fine, "hinge_end") < 1.6 * 0.04
    assert _cell_size_near(fine, "distal") > 0.15  # far from the refined boundary: still coarse
    with pytest.raises(GeometryError, match="unknown boundaries.*'tip'"):
        generate_shape(COMM, "wing", mesh=MeshSize(0.25, ("tip",)), **WING)


def test_scene_geometry_keys_build_domains():
    sc = load_scene(raw={"geometry": {"shape": "wing", **WING, "mesh_size": 0.3}})
    d = build_domain(sc.geometry, COMM)
    assert d.info["mesher"] == "gmsh" and set(d.regions) == {"hinge", "blade"}
    rect = build_domain(load_scene(raw={"geometry": {"nx": 4, "ny": 2}}).geometry, COMM)
    assert rect.info["mesher"] == "structured" and rect.mesh.topology.index_map(2).size_global == 4 * 2 * 4
    assert set(rect.regions) == {"tissue"}
    g = build_domain(load_scene(raw={"geometry": {"mesher": "gmsh", "mesh_size": 0.25}}).geometry, COMM)
    assert g.info["mesher"] == "gmsh"
    with pytest.raises(GeometryError, match="structured.*rectangle. only"):
        build_domain(load_scene(raw={"geometry": {"shape": "disk", "mesher": "structured"}}).geometry, COMM)
    with pytest.raises(GeometryError, match="no region named 'wingtip'.*blade.*hinge"):
        d.region_id("wingtip")


def _write_msh(path, physical: bool) -> None:
    with gmsh_session("t") as gmsh:
        geo = gmsh.model.geo
        p = [geo.addPoint(*xy, 0) for xy in [(0, 0), (2, 0), (2, 1), (0, 1)]]
        lines = [geo.addLine(p[i], p[(i + 1) % 4]) for i in range(4)]
        s = geo.addPlaneSurface([geo.addCurveLoop(lines)])
        geo.synchronize()
        if physical:
            gmsh.model.addPhysicalGroup(2, [s], 7, "sheet")
            gmsh.model.addPhysicalGroup(1, [lines[0]], 3, "floor")
            gmsh.model.addPhysicalGroup(1, [lines[2]], 4)  # unnamed: gets 'boundary4'
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.25)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(path))


def test_msh_file_with_and_without_physical_groups(tmp_path):
    good, bad = tmp_path / "good.msh", tmp_path / "bad.msh"
    _write_msh(good, True)
    _write_msh(bad, False)
    d = load_msh(good, MPI.COMM_SELF)
    assert d.regions == {"sheet": 7} and d.boundaries == {"floor": 3, "boundary4": 4}
    s = tag_summary(d)
    assert s["regions"]["sheet"] == pytest.approx(2.0) and s["boundaries"]["floor"] == pytest.approx(2.0)
    with pytest.raises(GeometryError, match="has no physical groups"):
        load_msh(bad, MPI.COMM_SELF)
    with pytest.raises(GeometryError, match="does not exist"):
        load_msh(tmp_path / "missing.msh", MPI.COMM_SELF)
    # through a scene, relative to the scene's directory
    (tmp_path / "s.toml").write_text('[geometry]\nshape = "file"\nfile = "good.msh"\n')
    sc = load_scene(tmp_path / "s.toml")
    assert build_domain(sc.geometry, MPI.COMM_SELF, base_dir=tmp_path).regions == {"sheet": 7}


def test_mesh_command_writes_xdmf_png_and_tags(tmp_path):
    from epimech.cli import main

    out = tmp_path / "m"
    assert main(["mesh", "--shape", "wing", "--set", "geometry.mesh_size=0.3", "--out", str(out)]) == 0
    tags = json.loads((out / "tags.json").read_text())
    assert set(tags["regions"]) == {"hinge", "blade"}
    assert tags["regions"]["hinge"]["area"] == pytest.approx(0.25 * 0.3)  # default hinge 0.25 x 0.3
    assert (out / "mesh.png").stat().st_size > 1000
    with dolfinx.io.XDMFFile(MPI.COMM_SELF, str(out / "mesh.xdmf"), "r") as f:
        mesh = f.read_mesh(name="mesh")
        ct = f.read_meshtags(mesh, name="regions")
    assert set(np.unique(ct.values)) == {tags["regions"]["hinge"]["id"], tags["regions"]["blade"]["id"]}
    assert main(["mesh", "--shape", "wing", "--set", "geometry.refine=['nowhere']", "--out", str(out)]) == 2


def test_scene_shape_choices_are_the_shapes_build_domain_knows():
    """geometry.shape is validated against epimech.scene.choices (the scene layer imports no
    geometry); it must list exactly the gmsh shapes (the rectangle among them) and 'file'."""
    from epimech.scene.choices import GEOMETRY_SHAPES
    from geometry.gmsh_shapes import GMSH_SHAPES

    assert sorted(GEOMETRY_SHAPES) == sorted((*GMSH_SHAPES, "file"))
