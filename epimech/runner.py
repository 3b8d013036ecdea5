"""Run a scene by path: load and validate it, pick the solver, run, report."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mpi4py import MPI

from .output import default_directory
from .scene import load_scene


def run_scene(path: Path, overrides: Sequence[str] = (), out: Path | None = None, *, force: bool = False,
              progress: bool = True, comm: MPI.Comm = MPI.COMM_WORLD):
    """Load, validate and run the scene at ``path``; returns the run summary."""
    from .simulation import Simulation

    scene = load_scene(path, overrides)
    if out is None:
        out = comm.bcast(default_directory(scene.name) if comm.rank == 0 else None, root=0)
    sim = Simulation(scene, comm)
    return sim.run(Path(out), force=force, progress=progress)


def restart_run(out: Path, overrides: Sequence[str] = (), *, progress: bool = True,
                comm: MPI.Comm = MPI.COMM_WORLD):
    """Continue the run in directory ``out`` from its checkpoint (the scene stored with it)."""
    from .checkpoint import check_restart_overrides, read_scene
    from .simulation import Simulation

    check_restart_overrides(list(overrides))
    raw, scene_file = read_scene(Path(out), comm)
    scene = load_scene(scene_file, overrides=overrides, raw=raw)  # the file only places relative paths
    return Simulation(scene, comm).run(Path(out), progress=progress, restart=True)
