"""Pictures of meshes and cell fields (matplotlib, drawn on rank 0 from data gathered over ranks),
and of uniform states: cell ellipses and flow arrows (the sweep command and the Fig. 4b/5 demos).

Every ``gather_*`` function is collective and returns the gathered data on rank 0 (None elsewhere);
the ``plot_*`` functions only draw on a matplotlib Axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # bootstrap: before dolfinx, petsc4py, mpi4py
from geometry import Domain

import dolfinx
from mpi4py import MPI


def _gather(comm: MPI.Comm, local: np.ndarray) -> np.ndarray | None:
    parts = comm.gather(local, root=0)  # None off rank 0
    return None if parts is None else np.concatenate(parts)


def owned_cells(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    return np.arange(mesh.topology.index_map(mesh.topology.dim).size_local, dtype=np.int32)


def gather_triangles(mesh: dolfinx.mesh.Mesh) -> np.ndarray | None:
    """(cells, 3, 2) vertex coordinates of every cell (owned cells of each rank, rank order)."""
    x = mesh.geometry.x[:, :2]
    dm = mesh.geometry.dofmaps[0][owned_cells(mesh)][:, :3]
    return _gather(mesh.comm, x[dm])


def gather_cell_values(mesh: dolfinx.mesh.Mesh, values: np.ndarray) -> np.ndarray | None:
    """Per-cell values (local cells first) in the order of :func:`gather_triangles`."""
    return _gather(mesh.comm, np.asarray(values)[: len(owned_cells(mesh))])


def cell_regions(domain: Domain) -> np.ndarray:
    """Region tag of every local cell (0: untagged)."""
    n = domain.mesh.topology.index_map(2).size_local
    out = np.zeros(n, dtype=np.int32)
    if domain.cell_tags is not None:
        idx = domain.cell_tags.indices < n
        out[domain.cell_tags.indices[idx]] = domain.cell_tags.values[idx]
    return out


def gather_boundary_segments(domain: Domain) -> dict[str, np.ndarray] | None:
    """Boundary name -> (facets, 2, 2) segment end points (owned facets)."""
    mesh = domain.mesh
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, 0)
    nf = mesh.topology.index_map(fdim).size_local
    vx = dolfinx.mesh.entities_to_geometry(mesh, fdim, np.arange(nf, dtype=np.int32))
    x = mesh.geometry.x[:, :2]
    out: dict[str, np.ndarray] = {}
    for name in domain.boundaries:
        f = domain.boundary_facets(name)
        f = f[f < nf]
        segments = _gather(mesh.comm, x[vx[f][:, :2]] if len(f) else np.zeros((0, 2, 2)))
        if segments is not None:
            out[name] = segments
    return out if mesh.comm.rank == 0 else None


def plot_cells(
    ax,
    tris: np.ndarray,
    values: np.ndarray,
    cmap: str = "viridis",
    label: str = "",
    vmin: float | None = None,
    vmax: float | None = None,
    edges: bool = False,
):
    """Flat-shaded cells coloured by ``values``; returns the collection (for a colour bar)."""
    from matplotlib.collections import PolyCollection

    pc = PolyCollection(
        tris,
        array=np.asarray(values),
        cmap=cmap,
        edgecolors="0.3" if edges else "face",
        linewidths=0.15 if edges else 0.4,
    )
    pc.set_clim(vmin, vmax)
    ax.add_collection(pc)
    ax.set_aspect("equal")
    ax.autoscale_view()
    if label:
        ax.figure.colorbar(pc, ax=ax, label=label, shrink=0.8)
    return pc


def plot_bars(
    ax, tris: np.ndarray, c: np.ndarray, theta: np.ndarray, spacing: float, scale: float | None = None, color: str = "k"
) -> None:
    """Cell-elongation bars: length proportional to c, along theta, one per ``spacing`` x ``spacing`` box."""
    from matplotlib.collections import LineCollection

    ctr = tris.mean(axis=1)
    key = np.floor(ctr / spacing).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    cmax = float(np.max(c)) if len(c) else 0.0
    s = scale if scale is not None else (0.9 * spacing / cmax if cmax > 0 else 0.0)
    half = 0.5 * s * c[first]
    d = np.stack([np.cos(theta[first]), np.sin(theta[first])], axis=1) * half[:, None]
    p = ctr[first]
    ax.add_collection(LineCollection(np.stack([p - d, p + d], axis=1), colors=color, linewidths=1.0))


def plot_domain(domain: Domain, path: str | Path, title: str = "") -> None:
    """PNG of the mesh: cells coloured by region, boundaries as coloured lines with a legend (collective)."""
    tris = gather_triangles(domain.mesh)
    reg = gather_cell_values(domain.mesh, cell_regions(domain))
    segs = gather_boundary_segments(domain)
    if tris is None or reg is None or segs is None:  # ranks other than 0
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    names = {v: k for k, v in domain.regions.items()}
    pastel = plt.get_cmap("Pastel1")
    colours = {tag: pastel(i % 9) for i, tag in enumerate(sorted(names))}
    facec = [colours.get(int(r), (0.9, 0.9, 0.9, 1.0)) for r in reg]
    ax.add_collection(PolyCollection(tris, facecolors=facec, edgecolors="0.35", linewidths=0.25))
    handles = [Patch(facecolor=colours[t], edgecolor="0.35", label=f"region {names[t]} ({t})") for t in sorted(names)]
    strong = plt.get_cmap("tab10")
    for i, (name, s) in enumerate(sorted(segs.items())):
        col = strong(i % 10)
        ax.add_collection(LineCollection(s, colors=[col], linewidths=2.5))
        handles.append(plt.Line2D([], [], color=col, lw=2.5, label=f"{name} ({domain.boundaries[name]})"))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_title(title or f"{len(tris)} cells")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def tag_summary(domain: Domain) -> dict[str, dict[str, float]]:
    """Region areas and boundary lengths by name (collective)."""
    import ufl

    mesh = domain.mesh
    out: dict[str, dict[str, float]] = {"regions": {}, "boundaries": {}}
    one = dolfinx.fem.Constant(mesh, 1.0)
    if domain.cell_tags is not None:
        dx = ufl.Measure("dx", domain=mesh, subdomain_data=domain.cell_tags)
        for name, tag in domain.regions.items():
            a = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * dx(tag)))
            out["regions"][name] = mesh.comm.allreduce(a, op=MPI.SUM)
    if domain.facet_tags is not None:
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=domain.facet_tags)
        for name, tag in domain.boundaries.items():
            a = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * ds(tag)))
            out["boundaries"][name] = mesh.comm.allreduce(a, op=MPI.SUM)
    return out


# --- uniform states: cell ellipses and flow arrows -------------------------------------------------


def ellipse_axes(M: np.ndarray) -> tuple[float, float, float]:
    """(a, b, angle in degrees) of the ellipse x^T M^-1 x = 1: semi-axes sqrt of the eigenvalues of M."""
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    a, b = np.sqrt(np.maximum(w[::-1], 0.0))
    return float(a), float(b), float(np.degrees(np.arctan2(V[1, 1], V[0, 1])))


def cell_patch(x: float, y: float, M: np.ndarray, size: float, **kw) -> Any:
    """The ellipse of shape M at (x, y), scaled so that a circle of area pi M0 has diameter ``size``."""
    from matplotlib.patches import Ellipse

    a, b, ang = ellipse_axes(M)
    r0 = np.sqrt(a * b)
    style = {"facecolor": "#9ecae1", "edgecolor": "#08519c", "lw": 0.8} | kw
    return Ellipse((x, y), size * a / r0, size * b / r0, angle=ang, **style)


def draw_cell(ax, x: float, y: float, M: np.ndarray, size: float, **kw) -> None:
    """A cell ellipse (:func:`cell_patch`) on ``ax``."""
    ax.add_patch(cell_patch(x, y, M, size, **kw))


def flow_patches(x: float, y: float, grad_v: np.ndarray, offset: float, length: float, scale: float, **kw) -> list:
    """Arrows along the principal axes of D = sym grad v, starting ``offset`` from (x, y): pointing
    outward along extension, inward along contraction; length ``length`` * |rate| / ``scale``."""
    from matplotlib.patches import FancyArrow

    D = 0.5 * (grad_v + grad_v.T)
    if not np.all(np.isfinite(D)) or scale <= 0:
        return []
    w, V = np.linalg.eigh(D)
    style = {"color": "#cb181d", "width": 0.006, "head_width": 0.03, "length_includes_head": True} | kw
    arrows = []
    for lam, e in zip(w, V.T, strict=True):
        ell = length * abs(lam) / scale
        if ell < 1e-2 * length:
            continue
        for sgn in (1.0, -1.0):
            near = np.array([x, y]) + sgn * e * offset
            far = near + sgn * e * ell
            base, tip = (near, far) if lam > 0 else (far, near)
            d = tip - base
            arrows.append(FancyArrow(base[0], base[1], d[0], d[1], **style))
    return arrows


def draw_flow(ax, x: float, y: float, grad_v: np.ndarray, offset: float, length: float, scale: float, **kw) -> None:
    """The flow arrows of :func:`flow_patches` on ``ax``."""
    for arrow in flow_patches(x, y, grad_v, offset, length, scale, **kw):
        ax.add_patch(arrow)


def cell_grid(
    ax,
    xs: Sequence[float] | np.ndarray,
    ys: Sequence[float] | np.ndarray,
    Ms: Sequence[np.ndarray],
    grad_vs: Sequence[np.ndarray],
    spacing: tuple[float, float],
) -> None:
    """Ellipses and flow arrows at every (x, y) of a parameter grid with the given spacing."""
    size = 0.45 * min(spacing)
    rates = [np.abs(np.linalg.eigvalsh(0.5 * (g + g.T))).max() for g in grad_vs if np.all(np.isfinite(g))]
    scale = max(rates) if rates else 0.0
    from matplotlib.collections import PatchCollection

    patches = []
    for x, y, M, g in zip(xs, ys, Ms, grad_vs, strict=True):
        if np.all(np.isfinite(M)):
            patches.append(cell_patch(x, y, M, size))
        arrows = flow_patches(
            x, y, g, 0.6 * size, 0.45 * size, scale, width=0.01 * min(spacing), head_width=0.06 * min(spacing)
        )
        patches.extend(arrows)
    # one collection: adding patches one by one recomputes the data limits each time
    ax.add_collection(PatchCollection(patches, match_original=True), autolim=False)
