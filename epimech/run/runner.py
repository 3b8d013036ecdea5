"""Run a scene by path: load and validate it, pick the solver (``solver.kind``), run, report."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.errors import EpimechError
from epimech.run.collective import on_root
from epimech.run.output.writers import default_directory
from epimech.scene.schema import Scene, load_scene

import dolfinx.jit
from mpi4py import MPI

if TYPE_CHECKING:
    from epimech.run.fem.simulation import Simulation
    from epimech.run.stepping.loop import RunSummary
    from epimech.run.uniform.run import UniformRun


def run_scene(
    path: Path,
    overrides: Sequence[str] = (),
    out: Path | None = None,
    *,
    force: bool = False,
    progress: bool = True,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> RunSummary:
    """Load (on rank 0), validate and run the scene at ``path``; returns the run summary."""
    scene = on_root(comm, lambda: load_scene(path, overrides))
    jit.repair_cache(comm=comm)
    if out is None:
        out = comm.bcast(default_directory(scene.name) if comm.rank == 0 else None, root=0)
    return run_loaded(scene, Path(out), force=force, progress=progress, comm=comm)


def restart_run(
    out: Path, overrides: Sequence[str] = (), *, progress: bool = True, comm: MPI.Comm = MPI.COMM_WORLD
) -> RunSummary:
    """Continue the run in directory ``out`` from its checkpoint (the scene stored with it)."""
    from epimech.run.output.checkpoint import check_restart_overrides, read_scene

    check_restart_overrides(list(overrides))
    raw, scene_file = read_scene(Path(out), comm)
    scene = load_scene(scene_file, overrides=overrides, raw=raw)  # the file only places relative paths
    jit.repair_cache(comm=comm)
    with make_run(scene, comm) as run:  # the solver is torn down on every rank when the run ends
        return run.run(Path(out), progress=progress, restart=True)


def make_run(
    scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD, cache: dict[Any, Any] | None = None
) -> Simulation | UniformRun:
    """The run object for ``solver.kind``: 'fem' (2D finite elements) or 'uniform' (uniform field).

    ``cache``: a dict in which uniform runs keep their compiled problems for reuse (sweeps). If building
    fails on a broken FFCx cache entry (a compile killed half-way), the entries FFCx gave up waiting
    for are removed with a warning (:func:`epimech.discretisation.jit.repair_cache`) and the run is
    built once more."""
    try:
        return _build(scene, comm, cache)
    except (TimeoutError, ImportError, RuntimeError, OSError) as e:
        if not jit.is_cache_failure(e):
            raise
        timeout = float(dolfinx.jit.get_options()["timeout"])  # FFCx waited this long for the entry
        if not jit.repair_cache(stale_after=timeout, comm=comm):
            raise EpimechError(f"the FFCx JIT cache ({jit.cache_directory()}) failed: {e}") from None
    return _build(scene, comm, cache)


def _build(scene: Scene, comm: MPI.Comm, cache: dict[Any, Any] | None) -> Simulation | UniformRun:
    kind = scene.solver.kind
    if kind == "uniform":
        from epimech.run.uniform.run import UniformRun

        return UniformRun(scene, comm, problems=cache)
    from epimech.run.fem.simulation import Simulation

    return Simulation(scene, comm)


def run_loaded(
    scene: Scene,
    out: Path,
    *,
    force: bool = False,
    progress: bool = True,
    comm: MPI.Comm = MPI.COMM_WORLD,
    quiet: bool = False,
    cache: dict[Any, Any] | None = None,
) -> RunSummary:
    """Run a validated scene into ``out`` with the solver it names."""
    with make_run(scene, comm, cache) as run:  # the solver is torn down on every rank when the run ends
        return run.run(Path(out), force=force, progress=progress, quiet=quiet)
