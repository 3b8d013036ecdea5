"""The output contract of a run directory (documented in the README):

- ``run.json``: resolved scene, versions, ranks, dofs, steps, timings, Newton iterations;
- ``series.h5``: one row per step of area averages (datasets ``t``, ``dt``, ``c``, ``theta``,
  ``M`` (n,2,2), ``grad_v`` (n,2,2), ``sigma`` (n,2,2), ``newton_iterations``, ...), and per region
  r of the mesh the group ``regions/<r>/`` (``area``, ``c``, ``theta``, ``elongation``, ``sigma``, ``Dr``);
- ``fields.xdmf``: one grid per output time on that time's (moving) mesh, holding every field:
  point data v, p, M, c, theta, cell data sigma, D_r, T s_dot (and ``region`` when the mesh has
  named regions); one file pair ``fields/NNNNNN.xdmf/.h5`` per output (see :class:`FieldWriter`);
- ``view.py``: a ParaView script that opens fields.xdmf (:mod:`epimech.run.paraview.view_script`);
- ``checkpoint/``: the state to resume from (``epimech run --restart``, :mod:`epimech.run.output.checkpoint`);
- ``run.log``: the log of the run.

Only rank 0 writes ``run.json``/``series.h5``; ``fields.xdmf`` is written collectively.
An existing directory is never reused unless ``force`` is given.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError
from epimech.run.collective import on_root

import dolfinx
from mpi4py import MPI


class OutputError(EpimechError, RuntimeError):
    """The output directory cannot be used."""


def prepare_directory(path: Path, comm: MPI.Comm, force: bool = False, marker: str = "run.json") -> Path:
    """Create ``path``; refuse an existing one unless ``force`` (then it is emptied if it holds ``marker``).
    Done on rank 0; every rank raises its error (collective)."""

    def create() -> Path:
        try:
            if path.exists():
                if not force:
                    raise exists_error(path)
                empty_run_directory(path, marker)
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"cannot create output directory '{path}': {e}") from None
        return path

    return on_root(comm, create)


def exists_error(path: Path) -> OutputError:
    """The refusal of an existing output directory without ``--force``."""
    return OutputError(
        f"output directory '{path}' already exists; choose another --out or pass --force to overwrite it"
    )


def empty_run_directory(path: Path, marker: str, keep: tuple[str, ...] = ()) -> None:
    """Remove everything in the existing directory ``path`` but the entries named in ``keep``; refuse
    (OutputError, nothing removed) one with other entries and no ``marker``: not an epimech output."""
    entries = [p for p in path.iterdir() if p.name not in keep]
    if entries and not (path / marker).exists():
        raise OutputError(
            f"'{path}' exists and does not look like an epimech output directory "
            f"(no {marker}); refusing to empty it even with --force"
        )
    for p in entries:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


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
        write_atomic(path, (json.dumps(_jsonable(dict(data)), indent=2, sort_keys=False) + "\n").encode())


def mean_angle(cT: np.ndarray) -> float:
    """Major-axis angle of a (mean) elongation tensor c Theta."""
    return 0.5 * math.atan2(cT[0, 1], cT[0, 0])


def state_row(
    t: float,
    dt: float,
    t_eval: float,
    its: int,
    cutbacks: int,
    *,
    c: float,
    elongation: np.ndarray,
    M: np.ndarray,
    step: Mapping[str, Any] | None,
    area: float,
    shape: Any,
) -> dict[str, Any]:
    """One series.h5 row (the output contract); ``step`` holds grad_v, sigma, Dr, entropy_production
    of the step just taken, evaluated at t_eval (None before the first step)."""
    nan22 = np.full((2, 2), np.nan)
    return {
        "t": t,
        "dt": dt,
        "t_eval": t_eval,
        "c": float(c),
        "theta": mean_angle(elongation),
        "elongation": elongation,
        "M": M,
        "grad_v": step["grad_v"] if step else nan22,
        "sigma": step["sigma"] if step else nan22,
        "Dr": step["Dr"] if step else nan22,
        "entropy_production": float(step["entropy_production"]) if step else np.nan,
        "area": float(area),
        "min_eig_M": shape.min_eigenvalue,
        "det_M_min": shape.det_min,
        "det_M_max": shape.det_max,
        "newton_iterations": int(its),
        "cutbacks": int(cutbacks),
    }


class SeriesWriter:
    """Append-only HDF5 table, one row per step; the file is closed after each write (kill-safe).

    ``buffered``: rows are kept in memory and written by :meth:`close` (for runs whose steps take
    microseconds, where opening the file per row would dominate). Otherwise rows are written at
    most every ``flush_interval`` seconds (0: every row), and by :meth:`close`: a killed run loses
    at most that much of its series (opening the file per row was 40 % of a small 2D run).
    """

    def __init__(
        self,
        path: Path,
        comm: MPI.Comm,
        attrs: Mapping[str, Any] | None = None,
        buffered: bool = False,
        flush_interval: float = 0.0,
    ) -> None:
        self.path = path
        self.comm = comm
        self.created = False
        self.attrs = dict(attrs or {})
        self.buffered = buffered
        self.flush_interval = flush_interval
        self._last_write = -math.inf
        self._rows: list[Mapping[str, Any]] = []

    def resume(self, rows: int) -> None:
        """Continue an existing table after its first ``rows`` rows (a restart drops the later ones)."""

        def cut() -> None:
            try:
                with h5py.File(self.path, "a") as f:
                    dsets: list[h5py.Dataset] = []
                    f.visititems(lambda _, obj: dsets.append(obj) if isinstance(obj, h5py.Dataset) else None)
                    n = min((d.shape[0] for d in dsets), default=0)
                    if n < rows:
                        raise OutputError(f"'{self.path}' has {n} rows, the checkpoint needs {rows}")
                    for d in dsets:
                        d.resize(rows, axis=0)
            except OSError as e:
                raise OutputError(f"cannot continue '{self.path}': {e}") from None

        on_root(self.comm, cut)
        self.created = True

    def append(self, row: Mapping[str, Any]) -> None:
        if self.comm.rank != 0:
            return
        self._rows.append(dict(row))
        if self.due():
            self._write(self._rows)
            self._rows = []
            self._last_write = time.monotonic()

    def due(self) -> bool:
        """Whether rows appended now would be written (``flush_interval`` has passed)."""
        return not self.buffered and time.monotonic() - self._last_write >= self.flush_interval

    def flush(self) -> None:
        """Write the rows kept so far (before a checkpoint, which counts the rows on disk)."""
        if self.comm.rank == 0 and self._rows:
            self._write(self._rows)
            self._rows = []
            self._last_write = time.monotonic()

    def close(self) -> None:
        """Write the rows kept so far."""
        self.flush()

    def _write(self, rows: list[Mapping[str, Any]]) -> None:
        """Append ``rows``. The file is created whole (in memory, then written and renamed); later rows
        extend it in place, after :func:`reserve` has made room for them: a full disk or a file size
        limit then fails before HDF5 writes (an HDF5 write that fails half-way leaves the file
        unreadable, earlier rows included)."""
        if not self.created:
            image = io.BytesIO()
            with h5py.File(image, "w") as f:
                for k, v in self.attrs.items():
                    f.attrs[k] = v
                self._append(f, rows, create=True)
            write_atomic(self.path, image.getvalue())
            self.created = True
            return
        reserve(self.path, (len(rows) + CHUNK_ROWS) * sum(np.asarray(v).nbytes for v in rows[0].values()) + 65536)
        # no HDF5 file lock: a reader that has series.h5 open (monitoring a run) must not crash the run
        with h5py.File(self.path, "a", locking=False) as f:
            self._append(f, rows)

    @staticmethod
    def _append(f: h5py.File, rows: list[Mapping[str, Any]], create: bool = False) -> None:
        for k, v in rows[0].items():
            if create:  # one HDF5 call per dataset (each costs ~1 ms: 17 datasets)
                a = np.asarray([r[k] for r in rows], dtype=np.int64 if isinstance(v, (int, np.integer)) else np.float64)
                f.create_dataset(k, data=a, maxshape=(None, *a.shape[1:]), chunks=(CHUNK_ROWS, *a.shape[1:]))
                continue
            d = f[k]
            n = d.shape[0]
            d.resize(n + len(rows), axis=0)
            d[n:] = np.asarray([r[k] for r in rows], dtype=d.dtype)


#: Rows per HDF5 chunk of series.h5.
CHUNK_ROWS = 64


def reserve(path: Path, nbytes: int) -> None:
    """Allocate ``nbytes`` of disk past the end of ``path`` (which HDF5 is about to extend in place):
    a full disk (ENOSPC) or a file size limit (EFBIG) raises OSError here, the file as it was. HDF5
    writes into the reserved bytes and truncates the file to its own end when it closes it."""
    with open(path, "r+b") as f:
        os.posix_fallocate(f.fileno(), f.seek(0, os.SEEK_END), nbytes)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename: a failed write (full disk)
    leaves the previous file, if any, and no partial one."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_bytes(data)
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


ET.register_namespace("xi", "https://www.w3.org/2001/XInclude")  # keep DOLFINx's xi:include prefix

#: The name of the temporal collection in ``fields.xdmf`` (one grid per output time in it).
SERIES_NAME = "fields"


def merged_grid(domain: ET.Element, part: Path) -> ET.Element:
    """One grid holding the mesh and every field of one output, from the XDMF that DOLFINx writes
    (a mesh grid, then one temporal collection per field, each field pointing to the mesh)."""
    grids = domain.findall("Grid")
    mesh = next((g for g in grids if g.get("GridType", "Uniform") == "Uniform"), None)
    if mesh is None or mesh.find("Topology") is None or mesh.find("Geometry") is None:
        raise OutputError(f"'{part}' has no mesh grid (Topology and Geometry)")
    if not any(g.get("GridType") == "Collection" for g in grids):
        return mesh  # already one grid (written by this writer)
    grid = ET.Element("Grid", {"Name": mesh.attrib["Name"], "GridType": "Uniform"})
    grid.extend([mesh.find("Topology"), mesh.find("Geometry")])  # type: ignore[list-item]
    for coll in (g for g in grids if g.get("GridType") == "Collection"):
        for field in coll.findall("Grid"):
            if grid.find("Time") is None and (stamp := field.find("Time")) is not None:
                grid.append(stamp)
            grid.extend(field.findall("Attribute"))
    for item in grid.iter("DataItem"):
        if "NumberType" not in item.attrib:  # DOLFINx's doubles: without this ParaView reads float32
            item.attrib.update({"NumberType": "Float", "Precision": "8"})
    return grid


def _write_xdmf(path: Path, domain_children: list[ET.Element]) -> None:
    """An XDMF 3 file with these grids in its Domain, replaced atomically."""
    root = ET.Element("Xdmf", {"Version": "3.0"})
    ET.SubElement(root, "Domain").extend(domain_children)
    ET.indent(root)
    tmp = path.with_suffix(".xdmf.tmp")
    tmp.write_text(
        '<?xml version="1.0"?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n' + ET.tostring(root, encoding="unicode") + "\n"
    )
    tmp.replace(path)


class FieldWriter:
    """XDMF output on a moving mesh, one grid per output time holding every field, that survives a
    killed run.

    Public interface (what the run loop uses): ``FieldWriter(path, mesh, start=0, notes=None)``,
    :meth:`write` ``(t, functions)`` (collective), :attr:`count` (outputs written, the checkpoint's
    ``fields_written``), :attr:`last_time` and :meth:`close`. Every file operation is in
    ``__init__`` and :meth:`write`.

    Each output is its own XDMF/HDF5 pair ``fields/NNNNNN.xdmf`` + ``.h5``: DOLFINx writes the mesh
    and the functions into it collectively (parallel HDF5, each rank its own nodes and cells), then
    rank 0 rewrites its XDMF as ONE grid with the mesh's topology and geometry, the time and every
    function as an attribute (P1: point data; DG0: cell data), its doubles marked as such. The pair
    is closed as soon as it is written: a killed run cannot leave an HDF5 file open (an HDF5 file open at SIGKILL is
    unreadable, earlier outputs included). ``fields.xdmf`` collects the grids as one temporal
    collection named :data:`SERIES_NAME`; rank 0 rewrites it atomically after each output.
    ``start`` > 0 continues a run (restart): outputs numbered ``start`` and above (written after
    the checkpoint) are removed first. ``notes``: name -> text, kept as XDMF ``Information`` on
    every grid (e.g. the region names of the ``region`` array).
    """

    def __init__(
        self, path: Path, mesh: dolfinx.mesh.Mesh, start: int = 0, notes: Mapping[str, str] | None = None
    ) -> None:
        self.mesh = mesh
        self.path = path
        self.dir = path.with_suffix("")
        self.count = start
        self.notes = dict(notes or {})
        self._grids: list[ET.Element] = []
        comm = mesh.comm
        if comm.rank == 0:
            self.dir.mkdir(exist_ok=True)
            for part in sorted(self.dir.glob("*.xdmf")):
                if int(part.stem) >= start:
                    part.unlink()
                    part.with_suffix(".h5").unlink(missing_ok=True)
                else:
                    self._collect(part)
            if start:
                self._write_index()
        comm.barrier()

    def write(self, t: float, functions: list[dolfinx.fem.Function]) -> None:
        """Output ``functions`` (P1 or DG0, on the writer's mesh) at time ``t`` on the current mesh."""
        name = f"mesh_{self.count}"
        part = self.dir / f"{self.count:06d}.xdmf"
        self.mesh.name = name
        xpath = f"/Xdmf/Domain/Grid[@Name='{name}']"
        with dolfinx.io.XDMFFile(self.mesh.comm, str(part), "w") as f:
            f.write_mesh(self.mesh)
            for fn in functions:
                f.write_function(fn, t, mesh_xpath=xpath)
        if self.mesh.comm.rank == 0:
            grid = merged_grid(ET.parse(part).getroot().find("Domain"), part)  # type: ignore[arg-type]
            for key, text in self.notes.items():
                ET.SubElement(grid, "Information", {"Name": key, "Value": text})
            _write_xdmf(part, [grid])
            self._collect(part)
            self._write_index()
        self.count += 1

    def _collect(self, part: Path) -> None:
        """Add one output's grid, with its HDF5 paths made relative to fields.xdmf."""
        domain = ET.parse(part).getroot().find("Domain")
        if domain is None:
            raise OutputError(f"'{part}' has no Domain element")
        grid = merged_grid(domain, part)
        prefix = f"{self.dir.name}/"
        for item in grid.iter("DataItem"):
            if item.get("Format") == "HDF" and item.text:
                item.text = prefix + item.text.strip()
        self._grids.append(grid)

    def _write_index(self) -> None:
        coll = ET.Element("Grid", {"Name": SERIES_NAME, "GridType": "Collection", "CollectionType": "Temporal"})
        coll.extend(self._grids)
        _write_xdmf(self.path, [coll])

    @property
    def last_time(self) -> float | None:
        """The time of the last output (None before the first), on every rank."""
        t = None
        if self.mesh.comm.rank == 0 and self._grids:
            stamp = self._grids[-1].find("Time")
            assert stamp is not None, "each grid of the temporal collection has a Time"
            t = float(stamp.attrib["Value"])
        return self.mesh.comm.bcast(t, root=0)

    def close(self) -> None:
        """Nothing stays open between outputs."""
