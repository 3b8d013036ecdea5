"""``epimech mesh (SCENE.toml | --shape SHAPE) [--set geometry.key=value ...] [--out DIR]``.

Builds the scene's domain (or a shape with default sizes) and writes ``DIR/mesh.xdmf`` (mesh, cell
tags 'regions', facet tags 'boundaries'), ``DIR/tags.json`` (tag names -> ids, region areas,
boundary lengths) and ``DIR/mesh.png`` (cells coloured by region, boundaries by name).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from epimech.commands import add_set_option
from epimech.console import emit, error

if TYPE_CHECKING:
    from epimech.scene.schema import Scene

    from mpi4py import MPI


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mesh",
        help="build and preview a scene's mesh and its named tags",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scene", type=Path, nargs="?", default=None, help="scene TOML file (its [geometry] is used)")
    p.add_argument("--shape", default=None, help="a geometry.shape instead of a scene (e.g. wing, disk, channel)")
    add_set_option(p, "geometry.KEY=VALUE")
    p.add_argument("--out", type=Path, default=Path("mesh"), help="output directory (default: ./mesh)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.errors import EpimechError
    from epimech.run.collective import on_root
    from epimech.scene.schema import load_scene

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    try:
        if (args.scene is None) == (args.shape is None):
            raise EpimechError("give either a scene file or --shape SHAPE")
        if args.scene is not None:
            scene = on_root(comm, lambda: load_scene(args.scene, args.overrides))
        else:
            scene = load_scene(raw={"geometry": {"shape": args.shape}}, overrides=args.overrides)
        summary = write_mesh_preview(scene, args.out, comm)
    except EpimechError as e:
        if comm.rank == 0:
            error(e)
        return 2
    if comm.rank == 0:
        emit(json.dumps(summary, indent=2))
        emit(f"epimech: mesh written to {args.out}/mesh.xdmf, mesh.png, tags.json")
    return 0


def write_mesh_preview(scene: Scene, out: Path, comm: MPI.Comm) -> dict[str, Any]:
    """Build the scene's domain and write mesh.xdmf, tags.json and mesh.png into ``out`` (collective)."""
    from epimech import _dolfinx  # noqa: F401
    from epimech.plotting import plot_domain, tag_summary
    from geometry import build_domain

    import dolfinx

    base = scene.path.parent if scene.path is not None else Path.cwd()
    domain = build_domain(scene.geometry, comm, base_dir=base)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    comm.barrier()
    mesh = domain.mesh
    mesh.name = "mesh"
    mesh.topology.create_connectivity(mesh.topology.dim - 1, mesh.topology.dim)
    with dolfinx.io.XDMFFile(comm, str(out / "mesh.xdmf"), "w") as f:
        f.write_mesh(mesh)
        for tags, name in ((domain.cell_tags, "regions"), (domain.facet_tags, "boundaries")):
            if tags is not None:
                tags.name = name
                f.write_meshtags(tags, mesh.geometry)
    sizes = tag_summary(domain)
    summary = {
        "shape": domain.info.get("shape"),
        "cells": mesh.topology.index_map(2).size_global,
        "vertices": mesh.topology.index_map(0).size_global,
        "regions": {n: {"id": i, "area": sizes["regions"].get(n)} for n, i in domain.regions.items()},
        "boundaries": {n: {"id": i, "length": sizes["boundaries"].get(n)} for n, i in domain.boundaries.items()},
        "info": domain.info,
    }
    if comm.rank == 0:
        (out / "tags.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_domain(domain, out / "mesh.png", title=f"{summary['shape']}: {summary['cells']} cells")
    return summary
