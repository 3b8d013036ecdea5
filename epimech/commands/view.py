"""``epimech view DIR [--field c] [--time T] [--out PNG]``: a quick look at a run without ParaView.

Draws one output of ``DIR/fields.xdmf`` (the one nearest to T; default the last) with matplotlib:
the field on the mesh (P1 arrays smoothly, cell arrays per cell), each sampled cell's shape M as an
ellipse (semi-axes the square roots of M's eigenvalues, all at one scale), and v as arrows.
``--field``: any array (c, theta, p, entropy_production, region, ...), a component (v_x, sigma_xy,
Dr_yy, M_xx, ...) or a vector's magnitude (v). For the full picture open ``DIR/view.py`` in ParaView.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from epimech.console import emit, error

if TYPE_CHECKING:
    from epimech.run.output.field_frames import Frame

COMPONENTS = {"x": (0,), "y": (1,), "xx": (0, 0), "xy": (0, 1), "yx": (1, 0), "yy": (1, 1)}
GLYPHS = 22  # sampled cells along the tissue's longer side
SIZE = (8.0, 5.0)  # inches, at DPI: the PNG is 1200 x 750 pixels
DPI = 150


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="draw a field of a run with cell shapes and velocity (PNG)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("dir", type=Path, help="run directory (holding fields.xdmf)")
    p.add_argument("--field", default="c", help="array, component (sigma_xx) or vector magnitude (v); default c")
    p.add_argument("--time", type=float, default=None, help="output time (the nearest one is drawn; default: last)")
    p.add_argument("--out", type=Path, default=None, help="PNG to write (default: DIR/view-FIELD-tT.png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.errors import EpimechError
    from epimech.run.output.field_frames import largest_norm, read_frame

    from mpi4py import MPI

    if MPI.COMM_WORLD.rank != 0:
        return 0
    try:
        if not (args.dir / "fields.xdmf").is_file():
            raise EpimechError(f"'{args.dir}' has no fields.xdmf (not a 2D run directory?)")
        frame = read_frame(args.dir / "fields.xdmf", args.time)
        out = args.out or args.dir / f"view-{args.field}-t{frame.t:.4g}.png"
        title = f"{args.dir.name}: {args.field} at t = {frame.t:.4g}"
        draw(frame, args.field, out, title=title, vmax=largest_norm(args.dir / "fields.xdmf", "v"))
    except EpimechError as e:
        error(e)
        return 2
    emit(f"epimech: t = {frame.t:.6g} drawn in {out}")
    return 0


def field_values(frame: Frame, name: str) -> tuple[np.ndarray, bool]:
    """(values, on the nodes) of ``name``: an array, ``array_component`` or a vector's magnitude."""
    from epimech.errors import EpimechError

    base, _, comp = name.rpartition("_") if name.rpartition("_")[2] in COMPONENTS else (name, "", "")
    for data, nodal in ((frame.point_data, True), (frame.cell_data, False)):
        if base in data:
            a = data[base]
            if comp and a.ndim == 1 + len(COMPONENTS[comp]):
                index: tuple[slice | int, ...] = (slice(None), *COMPONENTS[comp])
                return a[index], nodal
            if not comp and a.ndim == 1:
                return a, nodal
            if not comp and a.ndim == 2:
                return np.linalg.norm(a, axis=1), nodal
    names = sorted({*frame.point_data, *frame.cell_data})
    raise EpimechError(
        f"--field {name!r}: no such array or component; arrays: {', '.join(names)} "
        "(components as v_x, sigma_xy; a vector alone is its magnitude)"
    )


def sample_nodes(points: np.ndarray, n: int = GLYPHS) -> tuple[np.ndarray, float]:
    """One node per square of a lattice over the tissue (the nearest to its centre), and the spacing."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    h = float(max(hi - lo)) / n
    key = np.floor((points - lo) / h).astype(np.int64)
    centre = lo + (key + 0.5) * h
    dist = np.linalg.norm(points - centre, axis=1)
    order = np.lexsort((dist, key[:, 1], key[:, 0]))
    keys = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(keys[1:] != keys[:-1], axis=1)
    return order[first], h


def draw(frame: Frame, name: str, out: Path, title: str = "", vmax: float | None = None) -> None:
    """The field ``name`` on the mesh, M ellipses and v arrows at sampled nodes, into ``out``;
    ``vmax``: the speed drawn as an arrow 1.5 sample spacings long (the run's largest: a common scale
    over its outputs; default this output's)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection
    from matplotlib.tri import Triangulation

    values, nodal = field_values(frame, name)
    tri = Triangulation(frame.points[:, 0], frame.points[:, 1], frame.cells)
    fig, ax = plt.subplots(figsize=SIZE, dpi=DPI, layout="constrained")
    if nodal:
        img = ax.tripcolor(tri, values, cmap="viridis", shading="gouraud")
    else:
        img = ax.tripcolor(tri, facecolors=values, cmap="viridis")
    lo, hi = float(values.min()), float(values.max())
    if hi - lo <= 1e-9 * max(1.0, abs(hi)):  # a uniform field: no colours for its round-off
        img.set_clim(lo - 1e-3 * max(1.0, abs(lo)), hi + 1e-3 * max(1.0, abs(hi)))
    fig.colorbar(img, ax=ax, label=name, shrink=0.8)
    nodes, h = sample_nodes(frame.points)
    if "M" in frame.point_data:
        w, V = np.linalg.eigh(frame.point_data["M"][nodes])
        semi = np.sqrt(np.maximum(w, 0.0))  # (minor, major)
        scale = 0.8 * h / (2 * np.sqrt(np.mean(semi[:, 0] * semi[:, 1])))
        angles = np.degrees(np.arctan2(V[:, 1, 1], V[:, 0, 1]))
        ellipses = EllipseCollection(
            2 * scale * semi[:, 1], 2 * scale * semi[:, 0], angles, units="xy", offsets=frame.points[nodes],
            offset_transform=ax.transData, facecolors="none", edgecolors="white", linewidths=0.7,
        )  # fmt: skip
        ax.add_collection(ellipses)
    if "v" in frame.point_data:
        v = frame.point_data["v"][nodes]
        speed = np.linalg.norm(v, axis=1)
        top = vmax or float(speed.max())
        moving = speed > 1e-6 * top  # arrows shorter than a pixel are not drawn (round-off at rest)
        if moving.any():
            x = frame.points[nodes][moving]
            ax.quiver(x[:, 0], x[:, 1], v[moving, 0], v[moving, 1], color="#d62728", angles="xy",
                      scale_units="xy", scale=top / (1.5 * h), width=0.003)  # fmt: skip
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
