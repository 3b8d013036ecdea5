"""Parameter sweeps: one base scene, a grid of scene keys, every point run on a split communicator.

A sweep file (TOML)::

    [sweep]
    name = "fig4b"                      # label; default: the file name
    scene = "../scenes/contraction_elongation.toml"   # relative to the sweep file
    set = ["solver.kind=homogeneous"]   # overrides for every point (as `epimech run --set`)
    ranks_per_point = 1                 # ranks per group; the world size must be a multiple

    [grid]                              # the cartesian product of these values
    "model.zetaQ" = [-1.0, 0.0, 1.0]
    "loading.sigma_b" = { start = 0.01, stop = 10.0, num = 20, spacing = "log" }

The world communicator is split into groups of ``ranks_per_point`` ranks; point i runs on group
i mod (number of groups), into DIR/points/NNNN (a normal run directory). Rank 0 gathers one row
per point into DIR/sweep.csv and DIR/sweep.h5 and draws DIR/sweep.png (cell ellipses and flow
arrows over a 2-key grid; c and the strain rate against a 1-key grid).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError
from epimech.run.output import prepare_directory, write_json
from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA, SceneError, load_scene, read_toml

from mpi4py import MPI

SWEEP_KEYS = {"name", "scene", "set", "ranks_per_point"}
RANGE_KEYS = {"start", "stop", "num", "spacing"}


class SweepError(EpimechError, ValueError):
    """A sweep file that cannot be run; the message names the offending entry."""


@dataclass
class Sweep:
    name: str
    scene: Path
    overrides: list[str]
    ranks_per_point: int
    keys: list[str]
    values: list[list[Any]]
    path: Path | None = None
    points: list[dict[str, Any]] = field(default_factory=list)

    def point_overrides(self, i: int) -> list[str]:
        return self.overrides + [f"{k}={_toml_value(v)}" for k, v in self.points[i].items()]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _grid_values(key: str, spec: Any) -> list[Any]:
    if isinstance(spec, Mapping):
        unknown = set(spec) - RANGE_KEYS
        if unknown:
            raise SweepError(f"grid '{key}': unknown range key(s) {sorted(unknown)} (valid: {sorted(RANGE_KEYS)})")
        try:
            start, stop, num = float(spec["start"]), float(spec["stop"]), int(spec["num"])
        except KeyError as e:
            raise SweepError(f"grid '{key}': a range needs start, stop and num (missing {e})") from None
        spacing = spec.get("spacing", "linear")
        if num < 1:
            raise SweepError(f"grid '{key}': num = {num} must be >= 1")
        if spacing == "linear":
            return [float(x) for x in np.linspace(start, stop, num)]
        if spacing == "log":
            if start <= 0 or stop <= 0:
                raise SweepError(f"grid '{key}': a log range needs start, stop > 0")
            return [float(x) for x in np.geomspace(start, stop, num)]
        raise SweepError(f"grid '{key}': spacing = {spacing!r}: expected 'linear' or 'log'")
    if not isinstance(spec, list):
        raise SweepError(f"grid '{key}' must be a list of values or a range table {{start, stop, num}}")
    if not spec:
        raise SweepError(f"grid '{key}' is an empty list")
    return list(spec)


def parse_sweep(raw: Mapping[str, Any], path: Path | None = None) -> Sweep:
    """Validate a sweep table (see the module doc); every point's scene is loaded and checked."""
    for section in raw:
        if section not in ("sweep", "grid"):
            raise SweepError(f"unknown section '[{section}]' in the sweep file (valid: [sweep], [grid])")
    sw = raw.get("sweep", {})
    if not isinstance(sw, Mapping):
        raise SweepError("'[sweep]' must be a table")
    for k in sw:
        if k not in SWEEP_KEYS:
            raise SweepError(f"unknown key 'sweep.{k}' (valid keys: {', '.join(sorted(SWEEP_KEYS))})")
    if "scene" not in sw or not isinstance(sw["scene"], str):
        raise SweepError("'sweep.scene' (the base scene file) is required")
    base = Path(sw["scene"])
    if path is not None and not base.is_absolute():
        base = path.parent / base
    if not base.is_file():
        raise SweepError(f"sweep.scene: scene file '{base}' does not exist")
    overrides = sw.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise SweepError("'sweep.set' must be a list of 'section.key=value' strings")
    rpp = sw.get("ranks_per_point", 1)
    if isinstance(rpp, bool) or not isinstance(rpp, int) or rpp < 1:
        raise SweepError(f"'sweep.ranks_per_point' = {rpp!r}: must be an integer >= 1")
    grid = raw.get("grid", {})
    if not isinstance(grid, Mapping) or not grid:
        raise SweepError("the sweep has an empty grid: give at least one '[grid]' entry \"section.key\" = [values]")
    keys, values = [], []
    for key, spec in grid.items():
        section, dot, name = key.partition(".")
        if not dot or section not in SCHEMA or section in ARRAY_SECTIONS or name not in SCHEMA[section]:
            raise SweepError(f"grid key '{key}' is not a scene key (expected 'section.key' of docs/scene.md)")
        if any(o.partition("=")[0].strip() == key for o in overrides):
            raise SweepError(f"'{key}' is both in sweep.set and in the grid")
        keys.append(key)
        values.append(_grid_values(key, spec))
    name = sw.get("name") or (path.stem if path else "sweep")
    out = Sweep(str(name), base, list(overrides), rpp, keys, values, path)
    out.points = [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]
    for i in range(len(out.points)):
        try:
            load_scene(base, out.point_overrides(i))
        except SceneError as e:
            raise SweepError(f"sweep point {i} ({_label(out.points[i])}): {e}") from None
    return out


def load_sweep(path: str | Path) -> Sweep:
    p = Path(path)
    return parse_sweep(read_toml(p, "sweep", SweepError), p)


def _label(point: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in point.items())


def _summary_row(i: int, sweep: Sweep, run_dir: Path, status: str, error: str | None, wall: float) -> dict[str, Any]:
    import h5py

    row: dict[str, Any] = {"point": i, **sweep.points[i], "status": status, "error": error or "", "wall_time": wall}
    last = {"t": math.nan, "c": math.nan, "theta": math.nan}
    last_tensor = {k: [math.nan] * 4 for k in ("M", "grad_v", "sigma")}  # xx, xy, yx, yy
    steps = its = 0
    series = run_dir / "series.h5"
    if series.exists():
        with h5py.File(series) as f:
            if len(f["t"]):
                for k in ("t", "c", "theta"):
                    last[k] = float(f[k][-1])
                for k in last_tensor:
                    last_tensor[k] = [float(x) for x in np.ravel(f[k][-1])]
                steps = len(f["t"]) - 1
                its = int(np.sum(f["newton_iterations"][:]))
    row.update({"t_final": last["t"], "steps": steps, "newton_iterations": its, "c": last["c"], "theta": last["theta"]})
    for k, flat in last_tensor.items():
        for (a, b), v in zip(((0, 0), (0, 1), (1, 0), (1, 1)), flat, strict=True):
            row[f"{k}_{'xy'[a]}{'xy'[b]}"] = v
    return row


def run_sweep(
    sweep: Sweep, out: Path, comm: MPI.Comm = MPI.COMM_WORLD, force: bool = False, progress: bool = True
) -> list[dict[str, Any]]:
    """Run every point; returns the gathered rows (sorted by point) on every rank."""
    from epimech.run.runner import run_loaded

    rpp = sweep.ranks_per_point
    if comm.size % rpp:
        raise SweepError(f"sweep.ranks_per_point = {rpp} does not divide the {comm.size} MPI ranks")
    ngroups = comm.size // rpp
    group = comm.rank // rpp
    sub = comm.Split(group, comm.rank)
    prepare_directory(out, comm, force, marker="sweep.json")
    comm.barrier()
    npts = len(sweep.points)
    cfg = {
        "name": sweep.name,
        "scene": str(sweep.scene),
        "set": sweep.overrides,
        "grid": dict(zip(sweep.keys, sweep.values, strict=True)),
        "points": npts,
        "ranks": comm.size,
        "ranks_per_point": rpp,
        "groups": ngroups,
        "status": "running",
    }
    write_json(out / "sweep.json", cfg, comm)
    if comm.rank == 0 and progress:
        print(f"epimech: sweep '{sweep.name}': {npts} point(s) on {ngroups} group(s) of {rpp} rank(s)", flush=True)
    rows: list[dict[str, Any]] = []
    cache: dict = {}  # compiled uniform problems of this group, reused across its points
    t0 = time.perf_counter()
    for i in range(group, npts, ngroups):
        run_dir = out / "points" / f"{i:04d}"
        scene = load_scene(sweep.scene, sweep.point_overrides(i))
        started = time.perf_counter()
        status, error = "completed", None
        try:
            run_loaded(scene, run_dir, progress=False, comm=sub, quiet=True, cache=cache)
        except EpimechError as e:
            status, error = "failed", str(e)
        sub.barrier()
        if sub.rank == 0:
            rows.append(_summary_row(i, sweep, run_dir, status, error, time.perf_counter() - started))
        if comm.rank == 0 and progress:
            done = len(range(0, i + 1, ngroups))
            print(
                f"epimech: point {i} ({_label(sweep.points[i])}): {status}; rank 0 has run {done} of "
                f"{len(range(0, npts, ngroups))}",
                flush=True,
            )
    sub.Free()
    gathered = comm.gather(rows, root=0)
    result = None
    if comm.rank == 0:
        result = sorted((r for part in gathered for r in part), key=lambda r: r["point"])
        write_table(result, out, sweep)
        try:
            plot_sweep(result, sweep, out / "sweep.png")
        except Exception as e:  # noqa: BLE001 - a figure problem must not lose the table
            print(f"epimech: sweep.png not drawn: {e}")
        failed = [r["point"] for r in result if r["status"] != "completed"]
        cfg.update(
            {
                "status": "completed" if not failed else "completed with failures",
                "failed_points": failed,
                "wall_time": time.perf_counter() - t0,
            }
        )
        write_json(out / "sweep.json", cfg, MPI.COMM_SELF)
        if progress:
            print(
                f"epimech: sweep done in {cfg['wall_time']:.3g} s ({len(failed)} failed); table in {out / 'sweep.csv'}",
                flush=True,
            )
    return comm.bcast(result, root=0)


def write_table(rows: Sequence[Mapping[str, Any]], out: Path, sweep: Sweep) -> None:
    """sweep.csv (one row per point) and sweep.h5 (one dataset per column; grid keys as attributes)."""
    import h5py

    cols = list(rows[0])
    with open(out / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    with h5py.File(out / "sweep.h5", "w") as f:
        f.attrs["grid_keys"] = json.dumps(sweep.keys)
        f.attrs["scene"] = str(sweep.scene)
        f.attrs["set"] = json.dumps(sweep.overrides)
        for c in cols:
            vals = [r[c] for r in rows]
            if all(isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool) for v in vals):
                f.create_dataset(c, data=np.asarray(vals, dtype=float))
            else:
                f.create_dataset(c, data=np.asarray([str(v) for v in vals], dtype=h5py.string_dtype()))


def read_table(path: Path) -> dict[str, np.ndarray]:
    import h5py

    with h5py.File(path) as f:
        return {k: (f[k].asstr()[:] if f[k].dtype.kind == "O" else f[k][:]) for k in f}


def tensors(rows: Sequence[Mapping[str, Any]], name: str) -> list[np.ndarray]:
    return [np.array([[r[f"{name}_xx"], r[f"{name}_xy"]], [r[f"{name}_yx"], r[f"{name}_yy"]]]) for r in rows]


def plot_sweep(rows: Sequence[Mapping[str, Any]], sweep: Sweep, path: Path) -> None:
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
        X = np.searchsorted(ux, xs).astype(float)
        Y = np.searchsorted(uy, ys).astype(float)
        cell_grid(ax, X, Y, tensors(rows, "M"), tensors(rows, "grad_v"), (1.0, 1.0))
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
