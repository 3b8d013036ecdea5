"""Parameter sweeps: one base scene, a set of points (scene keys), run as an MPI batch.

A sweep file (TOML)::

    [sweep]
    name = "fig4b"                      # label; default: the file name
    scene = "../scenes/contraction_elongation.toml"   # relative to the sweep file
    set = ["solver.kind=uniform"]   # overrides for every point (as `epimech run --set`)
    ranks_per_point = 1                 # ranks per group; the world size must be a multiple
    batch_size = 0                      # uniform points per batch (0: split evenly over the groups)
    uniform_runs = false                # true: uniform points also write points/NNNN (series.h5)
    continuation = "model.betaQ"        # optional: along this grid axis, each point starts from
                                        # its neighbour's final state

and the points, one of:

    [grid]                              # the cartesian product of these values
    "model.zetaQ" = [-1.0, 0.0, 1.0]
    "loading.sigma_b" = { start = 0.01, stop = 10.0, num = 20, spacing = "log" }

    [points]                            # a list from a CSV file: a header of scene keys,
    csv = "points.csv"                  # one point per line (relative to the sweep file)

    [sample]                            # Latin-hypercube sampling of ranges
    method = "latin_hypercube"
    points = 200
    seed = 1
    [sample.ranges]
    "model.zetaQ" = { min = -1.0, max = 1.0 }
    "model.eta" = { min = 0.1, max = 10.0, spacing = "log" }

Uniform points of one structure (:func:`epimech.run.uniform.batch.batch_key`) are integrated together
as one vectorised system (:class:`epimech.run.uniform.batch.UniformBatch`); the others (2D)
are run one by one into DIR/points/NNNN. The work is cut into tasks (a batch, or one point) that
the rank groups take as they become free (an MPI counter: dynamic distribution); each task's rows
are appended to DIR/sweep.csv and DIR/sweep.h5 when it finishes (:mod:`epimech.run.sweep.table`),
so a killed sweep keeps them and ``--resume`` runs only the missing and failed points. At the end
rank 0 rewrites the table sorted by point and draws DIR/sweep.png.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError
from epimech.run.collective import on_root
from epimech.run.output.lock import OutputLock
from epimech.run.output.writers import write_json
from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA, SECTIONS, Scene, SceneError, load_scene, read_toml

from mpi4py import MPI

log = logging.getLogger(__name__)

SWEEP_KEYS = {"name", "scene", "set", "ranks_per_point", "batch_size", "uniform_runs", "continuation"}
RANGE_KEYS = {"start", "stop", "num", "spacing"}
SAMPLE_KEYS = {"method", "points", "seed", "ranges"}
SAMPLE_RANGE_KEYS = {"min", "max", "spacing"}
SAMPLING_METHODS = ("latin_hypercube",)
POINT_SECTIONS = ("grid", "points", "sample")
MAX_CELLS = 9  # sweep.png draws at most this many cells along an axis
SECTION_ATTRS = {section: attr for section, attr, _ in SECTIONS}


class SweepError(EpimechError, ValueError):
    """A sweep file that cannot be run; the message names the offending entry."""


@dataclass
class Sweep:
    name: str
    scene: Path
    overrides: list[str]
    ranks_per_point: int
    keys: list[str]
    values: list[list[Any]]  # the grid's values per key ([] for a point list or a sample)
    path: Path | None = None
    points: list[dict[str, Any]] = field(default_factory=list)
    sampling: dict[str, Any] = field(default_factory=dict)  # how the points were made (sweep.json)
    batch_size: int = 0
    uniform_runs: bool = False
    continuation: str | None = None
    scenes: list[Scene] = field(default_factory=list)  # each point's validated scene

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


def _check_key(key: str, overrides: Sequence[str], where: str) -> None:
    section, dot, name = key.partition(".")
    if not dot or section not in SCHEMA or section in ARRAY_SECTIONS or name not in SCHEMA[section]:
        raise SweepError(f"{where} key '{key}' is not a scene key (expected 'section.key' of docs/scene.md)")
    if any(o.partition("=")[0].strip() == key for o in overrides):
        raise SweepError(f"'{key}' is both in sweep.set and in the {where}")


def _grid(grid: Any, overrides: Sequence[str]) -> tuple[list[str], list[list[Any]], list[dict[str, Any]]]:
    if not isinstance(grid, Mapping) or not grid:
        raise SweepError("the sweep has an empty grid: give at least one '[grid]' entry \"section.key\" = [values]")
    keys, values = [], []
    for key, spec in grid.items():
        _check_key(key, overrides, "grid")
        keys.append(key)
        values.append(_grid_values(key, spec))
    return keys, values, [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]


def _csv_value(text: str) -> Any:
    """A CSV cell as TOML would read it (numbers, booleans), else the string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _csv_points(spec: Any, path: Path | None, overrides: Sequence[str]) -> tuple[list[str], list[dict[str, Any]]]:
    if not isinstance(spec, Mapping) or set(spec) != {"csv"} or not isinstance(spec["csv"], str):
        raise SweepError("'[points]' takes one key: csv = \"file.csv\" (a header of scene keys, one point per line)")
    f = Path(spec["csv"])
    if path is not None and not f.is_absolute():
        f = path.parent / f
    if not f.is_file():
        raise SweepError(f"points.csv: file '{f}' does not exist")
    with open(f, newline="") as fh:
        table = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    if len(table) < 2:
        raise SweepError(f"points.csv '{f}': needs a header of scene keys and at least one point")
    keys = [k.strip() for k in table[0]]
    for k in keys:
        _check_key(k, overrides, f"points.csv '{f.name}'")
    points = []
    for line, r in enumerate(table[1:], start=2):
        if len(r) != len(keys):
            raise SweepError(f"points.csv '{f}' line {line}: {len(r)} values for {len(keys)} keys")
        points.append({k: _csv_value(v.strip()) for k, v in zip(keys, r, strict=True)})
    return keys, points


def _sample(spec: Any, overrides: Sequence[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """Latin-hypercube sampling: each range is cut into ``points`` equal strata (in log for
    spacing = "log"), each stratum used once, at a uniform random place in it (seeded)."""
    if not isinstance(spec, Mapping):
        raise SweepError("'[sample]' must be a table")
    unknown = set(spec) - SAMPLE_KEYS
    if unknown:
        raise SweepError(f"unknown key(s) {sorted(unknown)} in [sample] (valid: {sorted(SAMPLE_KEYS)})")
    method = spec.get("method")
    if method not in SAMPLING_METHODS:
        raise SweepError(f"sample.method = {method!r} is not a known sampling (known: {', '.join(SAMPLING_METHODS)})")
    n, seed = spec.get("points"), spec.get("seed", 0)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"sample.points = {n!r}: must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SweepError(f"sample.seed = {seed!r}: must be an integer")
    ranges = spec.get("ranges")
    if not isinstance(ranges, Mapping) or not ranges:
        raise SweepError('[sample.ranges] is empty: give "section.key" = { min = ..., max = ... }')
    rng = np.random.default_rng(seed)
    keys, columns = [], []
    for key, r in ranges.items():
        _check_key(key, overrides, "sample")
        lo, hi, log = _sample_range(key, r)
        u = (rng.permutation(n) + rng.random(n)) / n
        columns.append(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo))
        keys.append(key)
    return keys, [{k: float(c[j]) for k, c in zip(keys, columns, strict=True)} for j in range(n)]


def _sample_range(key: str, r: Any) -> tuple[float, float, bool]:
    if not isinstance(r, Mapping):
        raise SweepError(f"sample range '{key}' must be a table {{ min = ..., max = ... }}")
    unknown = set(r) - SAMPLE_RANGE_KEYS
    if unknown:
        raise SweepError(f"sample range '{key}': unknown key(s) {sorted(unknown)} (valid: {sorted(SAMPLE_RANGE_KEYS)})")
    missing = [b for b in ("min", "max") if b not in r]
    if missing:
        raise SweepError(f"sample range '{key}' has no bound {' and '.join(missing)}: give min and max")
    lo, hi = r["min"], r["max"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (lo, hi)):
        raise SweepError(f"sample range '{key}': min and max must be finite numbers")
    if not lo < hi:
        raise SweepError(f"sample range '{key}': min = {lo} must be below max = {hi}")
    spacing = r.get("spacing", "linear")
    if spacing not in ("linear", "log"):
        raise SweepError(f"sample range '{key}': spacing = {spacing!r}: expected 'linear' or 'log'")
    if spacing == "log" and lo <= 0:
        raise SweepError(f"sample range '{key}': a log range needs min > 0")
    return float(lo), float(hi), spacing == "log"


def _options(sw: Mapping[str, Any], path: Path | None) -> tuple[Path, list[str]]:
    """The [sweep] table, checked: the base scene and the overrides of every point."""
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
    for name, least in (("ranks_per_point", 1), ("batch_size", 0)):
        v = sw.get(name, least)
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise SweepError(f"'sweep.{name}' = {v!r}: must be an integer >= {least}")
    if not isinstance(sw.get("uniform_runs", False), bool):
        raise SweepError("'sweep.uniform_runs' must be true or false")
    return base, list(overrides)


def _points(raw: Mapping[str, Any], path: Path | None, overrides: list[str]) -> tuple[Any, ...]:
    """(keys, grid values, points, how they were made) from [grid], [points] or [sample]."""
    given = [s for s in POINT_SECTIONS if s in raw]
    if len(given) > 1:
        raise SweepError(f"the sweep gives its points twice ([{'], ['.join(given)}]): use one of them")
    if given == ["points"]:
        keys, points = _csv_points(raw["points"], path, overrides)
        return keys, [], points, {"points": dict(raw["points"])}
    if given == ["sample"]:
        keys, points = _sample(raw["sample"], overrides)
        return keys, [], points, {"sample": dict(raw["sample"])}
    keys, values, points = _grid(raw.get("grid", {}), overrides)
    return keys, values, points, {"grid": dict(zip(keys, values, strict=True))}


def parse_sweep(raw: Mapping[str, Any], path: Path | None = None) -> Sweep:
    """Validate a sweep table (see the module doc); every point's scene is loaded and checked."""
    for section in raw:
        if section not in ("sweep", *POINT_SECTIONS):
            raise SweepError(
                f"unknown section '[{section}]' in the sweep file (valid: [sweep], [grid], [points], [sample])"
            )
    sw = raw.get("sweep", {})
    if not isinstance(sw, Mapping):
        raise SweepError("'[sweep]' must be a table")
    base, overrides = _options(sw, path)
    keys, values, points, sampling = _points(raw, path, overrides)
    cont = sw.get("continuation")
    if cont is not None and ("grid" not in sampling or cont not in keys):
        raise SweepError(f"sweep.continuation = {cont!r} must be one of the [grid] keys ({', '.join(keys)})")
    name = sw.get("name") or (path.stem if path else "sweep")
    out = Sweep(str(name), base, overrides, sw.get("ranks_per_point", 1), keys, values, path, points, sampling)
    out.batch_size, out.uniform_runs, out.continuation = sw.get("batch_size", 0), sw.get("uniform_runs", False), cont
    out.scenes = point_scenes(out)
    return out


def point_scenes(sweep: Sweep) -> list[Scene]:
    """Every point's scene. The first point with each value of each key is loaded and validated as
    a scene file with its overrides (an error names that point); the others are that base scene
    with the validated values put in (``dataclasses.replace``: ~1000x cheaper than a load)."""
    raw = read_toml(sweep.scene, "scene", SweepError)
    first: dict[tuple[str, str], int] = {}
    for i, p in enumerate(sweep.points):
        for k, v in p.items():
            first.setdefault((k, repr(v)), i)
    loaded: dict[int, Scene] = {}
    for i in sorted(set(first.values())):
        try:
            loaded[i] = load_scene(sweep.scene, sweep.point_overrides(i), raw=raw)
        except SceneError as e:
            raise SweepError(f"sweep point {i} ({_label(sweep.points[i])}): {e}") from None
    base = load_scene(sweep.scene, sweep.overrides, raw=raw)
    scenes = []
    for i, p in enumerate(sweep.points):
        if i in loaded:
            scenes.append(loaded[i])
            continue
        sections: dict[str, dict[str, Any]] = {}
        for k, v in p.items():
            section, _, name = k.partition(".")
            attr = SECTION_ATTRS[section]
            sections.setdefault(attr, {})[name] = getattr(getattr(loaded[first[(k, repr(v))]], attr), name)
        changed = {attr: dataclasses.replace(getattr(base, attr), **kv) for attr, kv in sections.items()}
        scenes.append(dataclasses.replace(base, **changed, overrides=tuple(sweep.point_overrides(i))))
    return scenes


def load_sweep(path: str | Path) -> Sweep:
    p = Path(path)
    return parse_sweep(read_toml(p, "sweep", SweepError), p)


def _label(point: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in point.items())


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
