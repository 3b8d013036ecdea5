"""The output contract of a run directory (documented in the README):

- ``run.json``: resolved scene, versions, ranks, dofs, steps, timings, Newton iterations;
- ``series.h5``: one row per step of area averages (datasets ``t``, ``dt``, ``c``, ``theta``,
  ``M`` (n,2,2), ``grad_v`` (n,2,2), ``sigma`` (n,2,2), ``newton_iterations``, ...), and per region
  r of the mesh the group ``regions/<r>/`` (``area``, ``c``, ``theta``, ``elongation``, ``sigma``, ``Dr``);
- ``fields.xdmf`` (+ ``.h5``): v, p, M, c, theta, sigma, D_r on the (moving) mesh;
- ``run.log``: the log of the run.

Only rank 0 writes ``run.json``/``series.h5``; ``fields.xdmf`` is written collectively.
An existing directory is never reused unless ``force`` is given.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from . import _dolfinx  # noqa: F401
import dolfinx
from mpi4py import MPI

from .errors import EpimechError


class OutputError(EpimechError, RuntimeError):
    """The output directory cannot be used."""


def prepare_directory(path: Path, comm: MPI.Comm, force: bool = False, marker: str = "run.json") -> Path:
    """Create ``path``; refuse an existing one unless ``force`` (then it is emptied if it holds ``marker``)."""
    err = None
    if comm.rank == 0:
        try:
            if path.exists():
                if not force:
                    raise OutputError(f"output directory '{path}' already exists; choose another --out or "
                                      "pass --force to overwrite it")
                if not (path / marker).exists() and any(path.iterdir()):
                    raise OutputError(f"'{path}' exists and does not look like an epimech output directory "
                                      f"(no {marker}); refusing to empty it even with --force")
                shutil.rmtree(path)
            path.mkdir(parents=True)
        except OutputError as e:
            err = str(e)
        except OSError as e:
            err = f"cannot create output directory '{path}': {e}"
    err = comm.bcast(err, root=0)
    if err:
        raise OutputError(err)
    return path


def default_directory(name: str) -> Path:
    """results/<scene>-<YYYYmmdd-HHMMSS>: a fresh folder per run when --out is not given."""
    return Path("results") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


#: Public name: data made JSON-serialisable (arrays to lists, non-finite floats to strings).
jsonable = _jsonable


def write_json(path: Path, data: Mapping[str, Any], comm: MPI.Comm) -> None:
    if comm.rank == 0:
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_jsonable(dict(data)), indent=2, sort_keys=False) + "\n")
        tmp.replace(path)


class SeriesWriter:
    """Append-only HDF5 table, one row per step; the file is closed after each write (kill-safe).

    ``buffered``: rows are kept in memory and written by :meth:`close` (for runs whose steps take
    microseconds, where opening the file per row would dominate). Otherwise rows are written at
    most every ``flush_interval`` seconds (0: every row), and by :meth:`close`: a killed run loses
    at most that much of its series (opening the file per row was 40 % of a small 2D run).
    """

    def __init__(self, path: Path, comm: MPI.Comm, attrs: Mapping[str, Any] | None = None,
                 buffered: bool = False, flush_interval: float = 0.0) -> None:
        self.path = path
        self.comm = comm
        self.created = False
        self.attrs = dict(attrs or {})
        self.buffered = buffered
        self.flush_interval = flush_interval
        self._last_write = -math.inf
        self._rows: list[Mapping[str, Any]] = []

    def append(self, row: Mapping[str, Any]) -> None:
        if self.comm.rank != 0:
            return
        self._rows.append(dict(row))
        now = time.monotonic()
        if not self.buffered and now - self._last_write >= self.flush_interval:
            self._write(self._rows)
            self._rows = []
            self._last_write = now

    def close(self) -> None:
        """Write buffered rows (nothing to do for an unbuffered writer)."""
        if self.comm.rank == 0 and self._rows:
            self._write(self._rows)
            self._rows = []

    def _write(self, rows: list[Mapping[str, Any]]) -> None:
        row = rows[0]
        with h5py.File(self.path, "a") as f:
            if not self.created:
                for k, v in self.attrs.items():
                    f.attrs[k] = v
                for k, v in row.items():
                    a = np.asarray(v, dtype=np.int64 if isinstance(v, (int, np.integer)) else np.float64)
                    f.create_dataset(k, shape=(0, *a.shape), maxshape=(None, *a.shape), dtype=a.dtype,
                                     chunks=(64, *a.shape))
                self.created = True
            for k in row:
                d = f[k]
                n = d.shape[0]
                d.resize(n + len(rows), axis=0)
                d[n:] = np.asarray([r[k] for r in rows], dtype=d.dtype)


class FieldWriter:
    """XDMF output on a moving mesh: each output writes the current mesh under a new name."""

    def __init__(self, path: Path, mesh: dolfinx.mesh.Mesh) -> None:
        self.mesh = mesh
        self.file = dolfinx.io.XDMFFile(mesh.comm, str(path), "w")
        self.count = 0

    def write(self, t: float, functions: list[dolfinx.fem.Function]) -> None:
        name = f"mesh_{self.count}"
        self.mesh.name = name
        self.file.write_mesh(self.mesh)
        xpath = f"/Xdmf/Domain/Grid[@Name='{name}']"
        for f in functions:
            self.file.write_function(f, t, mesh_xpath=xpath)
        self.count += 1

    def close(self) -> None:
        self.file.close()
