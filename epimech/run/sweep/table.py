"""A sweep's table, grown as points finish: DIR/sweep.csv and DIR/sweep.h5, one row per point.

Any group leader appends the rows of a finished task under an exclusive lock on DIR/sweep.lock
(``fcntl.flock``): a line of sweep.csv is complete or, if the process was killed while writing it,
the last line is cut and dropped when the table is read back (:func:`read_rows`). sweep.h5 is
appended in the same lock; a sweep that finishes (or is resumed to the end) rewrites both files
sorted by point from the rows of sweep.csv, so a sweep.h5 cut by a kill is rebuilt.
"""

from __future__ import annotations

import csv
import fcntl
import json
import logging
import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: Result columns after the point's keys (the tensors as _xx, _xy, _yx, _yy).
STATUS_COLUMNS = ("status", "error")
INT_COLUMNS = ("point", "steps", "newton_iterations")
TENSORS = ("M", "grad_v", "sigma")


def result_columns(keys: Sequence[str]) -> list[str]:
    cols = ["point", *keys, "status", "error", "wall_time", "t_final", "steps", "newton_iterations", "c", "theta"]
    return cols + [f"{k}_{a}{b}" for k in TENSORS for a, b in ("xx", "xy", "yx", "yy")]


def summary_row(
    i: int, point: Mapping[str, Any], final: Mapping[str, Any] | None, status: str, error: str | None, wall: float
) -> dict[str, Any]:
    """One table row from a point's last series row ``final`` (t, steps, newton_iterations, c,
    theta, M, grad_v, sigma; None: the point has no series, NaN)."""
    message = (error or "").replace("\n", " ")  # one line per row (read_rows splits lines)
    row: dict[str, Any] = {"point": i, **point, "status": status, "error": message, "wall_time": wall}
    f = final or {}
    row.update(
        {
            "t_final": float(f.get("t", math.nan)),
            "steps": int(f.get("steps", 0)),
            "newton_iterations": int(f.get("newton_iterations", 0)),
            "c": float(f.get("c", math.nan)),
            "theta": float(f.get("theta", math.nan)),
        }
    )
    for k in TENSORS:
        flat = np.ravel(f[k]) if k in f else [math.nan] * 4
        for name, v in zip(("xx", "xy", "yx", "yy"), flat, strict=True):
            row[f"{k}_{name}"] = float(v)
    return row


def series_final(run_dir: Path) -> dict[str, Any] | None:
    """The last row of a point's series.h5 (with its step and Newton-iteration counts), None without one."""
    import h5py

    series = run_dir / "series.h5"
    if not series.exists():
        return None
    with h5py.File(series) as f:
        if not len(f["t"]):
            return None
        final: dict[str, Any] = {k: f[k][-1] for k in ("t", "c", "theta", "M", "grad_v", "sigma")}
        final["steps"] = len(f["t"]) - 1
        final["newton_iterations"] = int(np.sum(f["newton_iterations"][:]))
    return final


@contextmanager
def locked(out: Path) -> Iterator[None]:
    with open(out / "sweep.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def append_rows(out: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], meta: Mapping[str, Any]) -> None:
    """Append finished points to sweep.csv and sweep.h5 (any rank; under the table's lock)."""
    if not rows:
        return
    with locked(out):
        path = out / "sweep.csv"
        new = not path.exists() or path.stat().st_size == 0
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(columns), lineterminator="\n")
            if new:
                w.writeheader()
            w.writerows(rows)
            fh.flush()
        try:
            _append_h5(out / "sweep.h5", rows, columns, meta)
        except OSError as e:  # sweep.csv holds the rows; the sweep's end rebuilds sweep.h5 from it
            log.warning("sweep.h5 not appended (%s); sweep.csv has the rows", e)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)


def _append_h5(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], meta: Mapping[str, Any]) -> None:
    import h5py

    with h5py.File(path, "a", locking=False) as f:
        if "point" not in f:
            for k, v in meta.items():
                f.attrs[k] = v
        for c in columns:
            vals = [r[c] for r in rows]
            numeric = c not in STATUS_COLUMNS and all(_is_number(v) for v in vals)
            if c not in f:
                dtype = float if numeric else h5py.string_dtype()
                f.create_dataset(c, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(256,))
            d = f[c]
            n = d.shape[0]
            d.resize(n + len(vals), axis=0)
            if d.dtype.kind == "f":
                d[n:] = np.asarray(vals, dtype=float)
            else:
                d[n:] = np.asarray([str(v) for v in vals], dtype=h5py.string_dtype())


def read_rows(out: Path, points: Sequence[Mapping[str, Any]]) -> dict[int, dict[str, Any]]:
    """The rows of sweep.csv by point (a line cut by a kill is dropped; the last row of a point
    counts); the key values come from the sweep's own points, the results are parsed by column."""
    path = out / "sweep.csv"
    if not path.exists():
        return {}
    rows: dict[int, dict[str, Any]] = {}
    with open(path, newline="") as fh:
        lines = fh.read().split("\n")
    if len(lines) < 2:
        return {}
    body = lines[:-1]  # after the last newline: nothing, or a line cut by a kill
    reader = csv.DictReader(body)
    for raw in reader:
        if None in raw or any(v is None for v in raw.values()):
            continue
        try:
            i = int(raw["point"])
        except (KeyError, ValueError):
            continue
        if not 0 <= i < len(points):
            continue
        row: dict[str, Any] = {"point": i, **points[i]}
        for k, v in raw.items():
            if k in row:
                continue
            row[k] = v if k in STATUS_COLUMNS else (int(v) if k in INT_COLUMNS else float(v))
        rows[i] = row
    return rows


def write_table(out: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str], meta: Mapping[str, Any]) -> None:
    """Rewrite sweep.csv and sweep.h5 with ``rows`` (sorted by point), atomically for the CSV."""
    with locked(out):
        tmp = out / "sweep.csv.tmp"
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(columns), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
        tmp.replace(out / "sweep.csv")
        h5 = out / "sweep.h5"
        h5.unlink(missing_ok=True)
        if rows:
            _append_h5(h5, rows, columns, meta)


def table_meta(keys: Sequence[str], scene: Path, overrides: Sequence[str]) -> dict[str, str]:
    return {"grid_keys": json.dumps(list(keys)), "scene": str(scene), "set": json.dumps(list(overrides))}
