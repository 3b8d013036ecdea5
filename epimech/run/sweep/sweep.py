"""Parameter sweeps run as an MPI batch: the points of a sweep file (parsed and checked by
:mod:`epimech.scene.sweep_file`, whose doc describes the file) run into one directory.

Uniform points of one structure (:func:`epimech.run.uniform.batch.batch_key`) are integrated together
as one vectorised system (:class:`epimech.run.uniform.batch.UniformBatch`); the others (2D)
are run one by one into DIR/points/NNNN. The work is cut into tasks (a batch, or one point) that
the rank groups take as they become free (an MPI counter: dynamic distribution); each task's rows
are appended to DIR/sweep.csv and DIR/sweep.h5 when it finishes (:mod:`epimech.run.sweep.table`),
so a killed sweep keeps them and ``--resume`` runs only the missing and failed points. At the end
rank 0 rewrites the table sorted by point and draws DIR/sweep.png.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.run.collective import on_root
from epimech.run.output.lock import OutputLock
from epimech.run.output.writers import write_json
from epimech.scene.sweep_file import Sweep, SweepError

from mpi4py import MPI

log = logging.getLogger(__name__)

MAX_CELLS = 9  # sweep.png draws at most this many cells along an axis


def run_sweep(
    sweep: Sweep,
    out: Path,
    comm: MPI.Comm = MPI.COMM_WORLD,
    force: bool = False,
    progress: bool = True,
    resume: bool = False,
) -> list[dict[str, Any]]:
    """Run every point (``resume``: only those that DIR's table lacks or has failed) under the lock of
    ``out`` (:mod:`epimech.run.output.lock`); returns the rows (sorted by point) on every rank."""
    rpp = sweep.ranks_per_point
    if comm.size % rpp:
        raise SweepError(f"sweep.ranks_per_point = {rpp} does not divide the {comm.size} MPI ranks")
    if resume:
        on_root(comm, lambda: _require_record(out))
    with OutputLock(out, comm).take() if resume else OutputLock(out, comm).create(force, marker="sweep.json"):
        return _run_locked(sweep, out, comm, progress, resume)


def _require_record(out: Path) -> None:
    if not (out / "sweep.json").is_file():
        raise SweepError(f"--resume: '{out}' is not a sweep directory (no sweep.json)")


def _run_locked(sweep: Sweep, out: Path, comm: MPI.Comm, progress: bool, resume: bool) -> list[dict[str, Any]]:
    """:func:`run_sweep` in ``out``, which this run holds the lock of (one live sweep per directory)."""
    from epimech.run.sweep.work import SweepWork

    rpp = sweep.ranks_per_point
    done = _resume_rows(sweep, out, comm) if resume else {}
    cfg = _config(sweep, comm, len(done))
    write_json(out / "sweep.json", cfg, comm)
    todo = [i for i in range(len(sweep.points)) if i not in done]
    if comm.rank == 0 and progress:
        log.info(
            "sweep '%s': %d of %d point(s) to run on %d group(s) of %d rank(s)",
            sweep.name,
            len(todo),
            len(sweep.points),
            comm.size // rpp,
            rpp,
        )
    t0 = time.perf_counter()
    SweepWork(sweep, out, comm, progress).run(todo)
    comm.barrier()
    return on_root(comm, lambda: _finish(sweep, out, cfg, t0, progress))


def _config(sweep: Sweep, comm: MPI.Comm, kept: int) -> dict[str, Any]:
    return {
        "name": sweep.name,
        "scene": str(sweep.scene),
        "set": sweep.overrides,
        **sweep.sampling,
        "keys": sweep.keys,
        "continuation": sweep.continuation,
        "points": len(sweep.points),
        "kept_from_before": kept,
        "ranks": comm.size,
        "ranks_per_point": sweep.ranks_per_point,
        "groups": comm.size // sweep.ranks_per_point,
        "status": "running",
    }


def _resume_rows(sweep: Sweep, out: Path, comm: MPI.Comm) -> dict[int, dict[str, Any]]:
    """The completed rows of the sweep in ``out`` (the same sweep, checked against its sweep.json)."""
    from epimech.run.sweep.table import read_rows, result_columns, table_meta, write_table

    def read() -> dict[int, dict[str, Any]]:
        cfg_path = out / "sweep.json"
        try:
            cfg = json.loads(cfg_path.read_text())
        except (OSError, ValueError) as e:
            raise SweepError(f"--resume: '{cfg_path}' cannot be read: {e}") from None
        same_scene = Path(cfg.get("scene", "")).resolve() == Path(sweep.scene).resolve()
        if not same_scene or cfg.get("set") != sweep.overrides:
            raise SweepError(
                f"--resume: '{out}' holds a sweep of another scene or other overrides "
                f"({cfg.get('scene')}, set {cfg.get('set')}; this file: {sweep.scene}, set {sweep.overrides})"
            )
        if cfg.get("points") != len(sweep.points) or cfg.get("keys", sweep.keys) != sweep.keys:
            raise SweepError(
                f"--resume: '{out}' holds a different sweep ({cfg.get('points')} points of "
                f"{cfg.get('keys')}; this file has {len(sweep.points)} of {sweep.keys})"
            )
        rows = {i: r for i, r in read_rows(out, sweep.points).items() if r["status"] == "completed"}
        # the table restarts from its completed rows (a sweep.h5 cut by the kill is rebuilt)
        meta = table_meta(sweep.keys, sweep.scene, sweep.overrides)
        write_table(out, [rows[i] for i in sorted(rows)], result_columns(sweep.keys), meta)
        return rows

    return on_root(comm, read)


def _finish(sweep: Sweep, out: Path, cfg: dict[str, Any], t0: float, progress: bool) -> list[dict[str, Any]]:
    """Rank 0: the table sorted by point (rewritten from sweep.csv), sweep.png, sweep.json."""
    from epimech.run.sweep.table import read_rows, result_columns, table_meta, write_table

    rows = read_rows(out, sweep.points)
    missing = [i for i in range(len(sweep.points)) if i not in rows]
    result = [rows[i] for i in sorted(rows)]
    write_table(out, result, result_columns(sweep.keys), table_meta(sweep.keys, sweep.scene, sweep.overrides))
    try:
        plot_sweep(result, sweep, out / "sweep.png")
    except Exception as e:  # noqa: BLE001 - a figure problem must not lose the table
        log.warning("sweep.png not drawn: %s", e)
    failed = [r["point"] for r in result if r["status"] != "completed"]
    cfg.update(
        {
            "status": "completed" if not failed and not missing else "completed with failures",
            "failed_points": failed,
            "missing_points": missing,
            "wall_time": time.perf_counter() - t0,
        }
    )
    write_json(out / "sweep.json", cfg, MPI.COMM_SELF)
    if progress:
        log.info("sweep done in %.3g s (%d failed); table in %s", cfg["wall_time"], len(failed), out / "sweep.csv")
    return result


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A sweep.h5 table: column name -> values (strings decoded)."""
    import h5py

    with h5py.File(path) as f:
        return {k: (f[k].asstr()[:] if f[k].dtype.kind == "O" else f[k][:]) for k in f}


def tensors(rows: Sequence[Mapping[str, Any]], name: str) -> list[np.ndarray]:
    """The 2x2 tensor ``name`` (columns name_xx, name_xy, name_yx, name_yy) of every row."""
    return [np.array([[r[f"{name}_xx"], r[f"{name}_xy"]], [r[f"{name}_yx"], r[f"{name}_yy"]]]) for r in rows]


def plot_sweep(rows: Sequence[Mapping[str, Any]], sweep: Sweep, path: Path) -> None:
    """sweep.png: cell shapes and flow over a 2-key grid, else c and strain rates along one key."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from epimech.plotting import cell_grid

    numeric = [
        k
        for k, vals in zip(sweep.keys, sweep.values, strict=True)
        if len(vals) > 1 and all(isinstance(v, (int, float)) for v in vals)
    ]
    fig, ax = plt.subplots(figsize=(6, 5))
    if len(numeric) >= 2:
        kx, ky = numeric[:2]
        xs, ys = [float(r[kx]) for r in rows], [float(r[ky]) for r in rows]
        ux, uy = np.unique(xs), np.unique(ys)
        # draw in grid-index units so that ellipses are round where c = 0
        X, Y = np.searchsorted(ux, xs), np.searchsorted(uy, ys)
        # at most MAX_CELLS cells per axis (every k-th grid value): a figure, not a table
        sx, sy = (math.ceil(len(u) / MAX_CELLS) for u in (ux, uy))
        keep = [j for j in range(len(rows)) if X[j] % sx == 0 and Y[j] % sy == 0]
        ux, uy = ux[::sx], uy[::sy]
        X, Y = (X[keep] // sx).astype(float), (Y[keep] // sy).astype(float)
        kept = [rows[j] for j in keep]
        cell_grid(ax, X, Y, tensors(kept, "M"), tensors(kept, "grad_v"), (1.0, 1.0))
        ax.set_xticks(range(len(ux)), [f"{v:.3g}" for v in ux], rotation=45)
        ax.set_yticks(range(len(uy)), [f"{v:.3g}" for v in uy])
        ax.set_xlim(-0.7, len(ux) - 0.3)
        ax.set_ylim(-0.7, len(uy) - 0.3)
        ax.set_aspect("equal")
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(f"{sweep.name}: final cell shape and flow")
    else:
        k = numeric[0] if numeric else sweep.keys[0]
        x = np.array([float(r[k]) if isinstance(r[k], (int, float)) else i for i, r in enumerate(rows)])
        ax.plot(x, [r["c"] for r in rows], "o-", label="c")
        ax.plot(x, [r["grad_v_xx"] for r in rows], "s-", label="d_x v_x")
        ax.plot(x, [r["grad_v_xy"] for r in rows], "^-", label="d_y v_x")
        ax.set_xlabel(k)
        ax.legend()
        ax.set_title(f"{sweep.name}: final state")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
