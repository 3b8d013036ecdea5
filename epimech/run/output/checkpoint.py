"""Checkpoint/restart of a run, N-to-M (written on N ranks, read on any number).

The checkpoint (``<run>/checkpoint/state.h5``) holds everything that defines the state of a run:

- per cell, keyed by the cell's *original* (input) index, which does not depend on the
  partition: the current mesh geometry (the Lagrangian mesh moves), the initial geometry (to check
  that the restarted scene builds the same mesh), and the cell dofs of the state ``w`` = (v, p, q)
  (the Newton initial guess of the next step), of q_n, q_{n-1} (BDF2 history) and of the previous
  mesh displacement d = x_n - x_{n-1};
- the loop state: t, step, dt_prev, Newton iteration count, the step controller's state, how many
  rows series.h5 and how many outputs fields.xdmf had; the resolved scene (JSON).

A uniform run (``solver.kind = 'uniform'``) has no mesh: its checkpoint holds its state arrays
(M_n, M_{n-1}, the last step's unknowns, the tissue area) by name (:func:`write_arrays`), with the
same loop state and scene, in the same file.

Everything derived (M_n from q_n, boundary data, the loading constants, scheme coefficients) is
recomputed. A dof's position within its cell is fixed by the cell's vertex order, which DOLFINx
keeps from the input, so (original cell, local dof) names the same node on any partition (Lagrange
elements of degree <= 2 have at most one dof per edge: no orientation to match).

Rank 0 gathers, builds the file in memory with (serial) h5py, writes it into ``state.h5.tmp`` and
renames it: a run killed while writing, or a full disk, keeps its previous checkpoint. Every rank
reads the file on restart. The io4dolfinx / adios4dolfinx packages cannot be used on this stack:
both require the ``fenics-dolfinx`` distribution (this stack ships DOLFINx as
``dolfinx-solver-real``), and their parallel backends need MPI-enabled ADIOS2 Python bindings or h5py, while the PyPI
wheels of both are serial.
"""

from __future__ import annotations

import contextlib
import io
import json
import signal
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.errors import EpimechError
from epimech.run.collective import on_root
from epimech.run.output.writers import write_atomic

import dolfinx
from mpi4py import MPI

DIRECTORY = "checkpoint"
STATE_FILE = "state.h5"
FORMAT_VERSION = 1


class CheckpointError(EpimechError, RuntimeError):
    """A checkpoint that is missing, unreadable or does not fit the run."""


class RunInterrupted(EpimechError):
    """A run stopped by a signal after writing a checkpoint; ``epimech run --restart`` resumes it."""


@dataclass
class LoopState:
    """The time loop's own state (besides the fields)."""

    t: float = 0.0
    step: int = 0
    dt_prev: float | None = None
    newton_iterations: int = 0
    control: dict[str, Any] = field(default_factory=dict)
    fields_written: int = 0
    series_rows: int = 0


# --- cellwise gather/scatter ----------------------------------------------------------


def _cell_dofs(V: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """(local cells, dofs per cell * bs): the unrolled local dof indices of every local cell."""
    dm = V.dofmap
    bs = dm.bs
    cells = dm.list
    if bs == 1:
        return cells
    return (cells[:, :, None] * bs + np.arange(bs)[None, None, :]).reshape(cells.shape[0], -1)


def _owned_cells(mesh: dolfinx.mesh.Mesh) -> int:
    return mesh.topology.index_map(mesh.topology.dim).size_local


def _original_index(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    return np.asarray(mesh.topology.original_cell_index, dtype=np.int64)


def _gather_rows(mesh: dolfinx.mesh.Mesh, rows: np.ndarray) -> np.ndarray | None:
    """Rows of the owned cells, ordered by original cell index on rank 0 (None elsewhere)."""
    n = _owned_cells(mesh)
    idx = _original_index(mesh)[:n]
    parts = mesh.comm.gather((idx, rows[:n]), root=0)
    if mesh.comm.rank != 0:
        return None
    total = sum(len(i) for i, _ in parts)
    out = np.empty((total, *rows.shape[1:]), dtype=rows.dtype)
    for i, r in parts:
        out[i] = r
    return out


def function_rows(f: dolfinx.fem.Function) -> np.ndarray:
    return f.x.array[_cell_dofs(f.function_space)]


def geometry_rows(mesh: dolfinx.mesh.Mesh) -> np.ndarray:
    return mesh.geometry.x[mesh.geometry.dofmaps[0]][:, :, :2]


def set_function(f: dolfinx.fem.Function, table: np.ndarray) -> None:
    """Values of every local dof (owned and ghost) from a table of rows by original cell index."""
    mesh = f.function_space.mesh
    dofs = _cell_dofs(f.function_space)
    idx = _original_index(mesh)[: dofs.shape[0]]
    f.x.array[dofs.ravel()] = table[idx].reshape(-1)


def set_geometry(mesh: dolfinx.mesh.Mesh, table: np.ndarray) -> None:
    gd = mesh.geometry.dofmaps[0]
    idx = _original_index(mesh)[: gd.shape[0]]
    mesh.geometry.x[gd.ravel(), :2] = table[idx].reshape(-1, 2)


# --- writing and reading ----------------------------------------------------------------


def checkpoint_path(out: Path) -> Path:
    return out / DIRECTORY / STATE_FILE


def write_checkpoint(
    out: Path,
    problem: Any,
    state: LoopState,
    scene: Mapping[str, Any],
    geometry0: np.ndarray,
    scene_file: Path | None = None,
    extra: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write the state of ``problem`` (a :class:`epimech.discretisation.problem.StepProblem`) and the loop (collective).

    ``geometry0``: :func:`geometry_rows` of the mesh as the scene built it (before it moved);
    ``scene_file``: the scene's TOML file (relative paths in the scene are relative to its folder);
    ``extra``: arrays alike on every rank, stored by name (read back with :func:`read_arrays`), e.g.
    the state of the uniform companion run that feeds an Eulerian inflow.
    """
    mesh = problem.domain.mesh
    comm = mesh.comm
    tables = {
        "geometry0": _gather_rows(mesh, geometry0),
        "geometry": _gather_rows(mesh, geometry_rows(mesh)),
        "w": _gather_rows(mesh, function_rows(problem.w)),
        "q_n": _gather_rows(mesh, function_rows(problem.q_n)),
        "q_nm1": _gather_rows(mesh, function_rows(problem.q_nm1)),
    }
    if (d_prev := getattr(problem.frame, "d_prev", None)) is not None:  # moving-mesh frames only
        tables["d_prev"] = _gather_rows(mesh, function_rows(d_prev))
    tables.update(extra or {})
    meta = {"solver": "fem", "formulation": problem.formulation.name, "dofs": problem.num_dofs}
    return _write_file(out, comm, tables, state, meta, scene, scene_file)


def _write_file(
    out: Path,
    comm: MPI.Comm,
    tables: Mapping[str, np.ndarray | None],
    state: LoopState,
    meta: Mapping[str, Any],
    scene: Mapping[str, Any],
    scene_file: Path | None,
) -> Path:
    """Rank 0 writes ``tables`` (gathered) and the metadata into ``state.h5.tmp`` and renames it
    (collective: every rank raises a failure)."""
    path = checkpoint_path(out)

    def write() -> Path:
        image = io.BytesIO()  # built in memory: HDF5 never writes to a full disk (which leaves it unusable)
        with h5py.File(image, "w") as f:
            for k, v in tables.items():
                f.create_dataset(k, data=v)
            f.attrs["state"] = json.dumps(
                {
                    **asdict(state),
                    **meta,
                    "format": FORMAT_VERSION,
                    "ranks": comm.size,
                    "scene_file": str(Path(scene_file).resolve()) if scene_file else None,
                }
            )
            f.attrs["scene"] = json.dumps(scene)
        try:
            path.parent.mkdir(exist_ok=True)
            write_atomic(path, image.getvalue())  # through state.h5.tmp: a failure keeps the previous one
        except OSError as e:
            raise CheckpointError(
                f"cannot write the checkpoint '{path}': {e} (the previous checkpoint, if any, is kept)"
            ) from None
        return path

    return on_root(comm, write)


def write_arrays(
    out: Path,
    comm: MPI.Comm,
    arrays: Mapping[str, np.ndarray],
    state: LoopState,
    *,
    solver: str,
    scene: Mapping[str, Any],
    scene_file: Path | None = None,
) -> Path:
    """The checkpoint of a run whose state is a few arrays held alike on every rank (the uniform run,
    ``solver.kind = 'uniform'``): ``arrays`` by name, and the loop ``state`` (collective)."""
    return _write_file(out, comm, dict(arrays), state, {"solver": solver}, scene, scene_file)


def read_arrays(
    out: Path, comm: MPI.Comm, names: tuple[str, ...], *, solver: str
) -> tuple[dict[str, np.ndarray], LoopState]:
    """The arrays ``names`` and the loop state of a checkpoint written by :func:`write_arrays`."""
    meta = _check_meta(out, comm, solver)

    def read() -> dict[str, np.ndarray]:
        try:
            with h5py.File(checkpoint_path(out), "r") as f:
                missing = [k for k in names if k not in f]
                if missing:
                    raise KeyError(f"no {', '.join(missing)}")
                return {k: f[k][...] for k in names}
        except (OSError, KeyError) as e:
            raise CheckpointError(f"the checkpoint '{checkpoint_path(out)}' cannot be read: {e}") from None

    arrays = on_root(comm, read)
    return arrays, LoopState(**{k: meta[k] for k in LoopState.__dataclass_fields__})


def _check_meta(out: Path, comm: MPI.Comm, solver: str) -> dict[str, Any]:
    """The checkpoint's metadata, checked to be of this format and of a ``solver`` run."""
    meta = _read_attr(out, comm, "state")
    if meta.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint format {meta.get('format')} is not {FORMAT_VERSION}")
    if meta.get("solver", "fem") != solver:
        raise CheckpointError(
            f"the checkpoint in '{out}' is of a solver.kind = '{meta.get('solver', 'fem')}' run, "
            f"the scene asks for '{solver}'"
        )
    return meta


#: Scene keys a restart may change (``--set``): they do not change the state or how it evolves.
RESTART_OVERRIDES = (
    "time.t_end",
    "time.max_cutbacks",
    "output.interval",
    "output.checkpoint_interval",
    "output.checkpoint_min_seconds",
)


def read_scene(out: Path, comm: MPI.Comm) -> tuple[dict[str, Any], Path | None]:
    """The resolved scene stored with the checkpoint of run directory ``out``, as a raw scene table,
    and the scene file it came from (None for a scene given as a table)."""
    data = _read_attr(out, comm, "scene")
    scene_file = _read_attr(out, comm, "state").get("scene_file")

    def strip(table: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in table.items() if v is not None}  # unset optional keys

    raw = {sec: [strip(e) for e in tbl] if isinstance(tbl, list) else strip(tbl) for sec, tbl in data.items()}
    return raw, Path(scene_file) if scene_file else None


def check_restart_overrides(overrides: list[str]) -> None:
    from epimech.scene.schema import SceneError, parse_override

    for text in overrides:
        section, key, _ = parse_override(text)
        if f"{section}.{key}" not in RESTART_OVERRIDES:
            raise SceneError(
                f"--set {text!r}: '{section}.{key}' cannot be changed on a restart (it would not "
                f"continue the same run); allowed: {', '.join(RESTART_OVERRIDES)}"
            )


def _read_attr(out: Path, comm: MPI.Comm, name: str) -> dict[str, Any]:
    path = checkpoint_path(out)

    def read() -> Any:
        if not path.is_file():
            raise CheckpointError(
                f"no checkpoint in '{out}' ({DIRECTORY}/{STATE_FILE} is missing): the run stopped before "
                "its first checkpoint (see output.checkpoint_interval); start it again"
            )
        try:
            with h5py.File(path, "r") as f:
                return f.attrs[name]
        except (OSError, KeyError) as e:
            raise CheckpointError(f"the checkpoint '{path}' cannot be read: {e}") from None

    return json.loads(on_root(comm, read))


def read_checkpoint(out: Path, problem: Any, geometry0: np.ndarray | None = None) -> LoopState:
    """Load the checkpoint of ``out`` into ``problem`` (collective); returns the loop state."""
    mesh = problem.domain.mesh
    comm = mesh.comm
    meta = _check_meta(out, comm, "fem")
    if meta["formulation"] != problem.formulation.name:
        raise CheckpointError(
            f"the checkpoint holds model.formulation = '{meta['formulation']}', "
            f"the scene asks for '{problem.formulation.name}'"
        )
    with h5py.File(checkpoint_path(out), "r") as f:
        tables = {k: f[k][...] for k in ("geometry", "geometry0", "w", "q_n", "q_nm1", "d_prev") if k in f}
    n_cells = mesh.topology.index_map(mesh.topology.dim).size_global
    ok = tables["geometry"].shape[0] == n_cells and tables["w"].shape[1:] == function_rows(problem.w).shape[1:]
    if ok and geometry0 is not None:
        idx = _original_index(mesh)[: geometry0.shape[0]]
        scale = max(1.0, float(np.abs(tables["geometry0"]).max()))
        ok = bool(np.abs(tables["geometry0"][idx] - geometry0).max(initial=0.0) <= 1e-12 * scale)
    if not comm.allreduce(ok, op=MPI.LAND):
        raise CheckpointError(
            f"the checkpoint in '{out}' does not fit the mesh/spaces the scene builds "
            f"({n_cells} cells, {problem.num_dofs} dofs; checkpoint: "
            f"{tables['geometry'].shape[0]} cells, {meta['dofs']} dofs)"
        )
    set_geometry(mesh, tables["geometry"])
    for name in ("w", "q_n", "q_nm1"):
        set_function(getattr(problem, name), tables[name])
    if (d_prev := getattr(problem.frame, "d_prev", None)) is not None:
        if "d_prev" not in tables:
            raise CheckpointError(
                f"the checkpoint in '{out}' has no mesh displacement for the {problem.frame.name} frame"
            )
        set_function(d_prev, tables["d_prev"])
    problem.w_start.x.array[:] = problem.w.x.array
    problem.predictor.forget()
    problem.update_shape()
    keys = {k: meta[k] for k in LoopState.__dataclass_fields__}
    return LoopState(**keys)


# --- signals ----------------------------------------------------------------------------


class StopRequest:
    """Set by SIGTERM/SIGINT; the time loop polls it (collectively) between steps."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self.previous: dict[int, Any] = {}

    def handler(self, signum: int, frame: Any) -> None:
        if self.signal is not None:  # a second signal: stop now
            raise KeyboardInterrupt
        self.signal = signum

    def requested(self, comm: MPI.Comm) -> str | None:
        """The signal's name if any rank received one (every rank gets the same answer)."""
        s = comm.allreduce(self.signal or 0, op=MPI.MAX)
        return signal.Signals(s).name if s else None

    def restore(self) -> None:
        for s, h in self.previous.items():
            signal.signal(s, h)
        self.previous = {}


def stop_on_signals(signals: tuple[int, ...] = (signal.SIGTERM, signal.SIGINT)) -> StopRequest:
    """Install handlers that turn the signals into a stop request; ``restore()`` puts the old ones back."""
    req = StopRequest()
    for s in signals:
        with contextlib.suppress(ValueError):  # not the main thread: signals stay as they are
            req.previous[s] = signal.signal(s, req.handler)
    return req
