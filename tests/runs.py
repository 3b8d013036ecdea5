"""Helpers to run small scenes inside tests and read their outputs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import h5py
import numpy as np

from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import load_scene

from mpi4py import MPI


def run_raw(raw: dict[str, Any], out: Path, overrides: tuple[str, ...] = (), comm: MPI.Comm = MPI.COMM_WORLD):
    """Validate and run a scene table into ``out``; returns the run summary."""
    scene = load_scene(raw=raw, overrides=overrides)
    return Simulation(scene, comm).run(out, progress=False)


def read_series(out: Path, comm: MPI.Comm = MPI.COMM_WORLD) -> dict[str, np.ndarray]:
    """series.h5 as arrays by dataset path (``c``, ``regions/blade/c``, ...), on every rank (read on
    rank 0, broadcast)."""
    data = None
    if comm.rank == 0:
        data = {}
        with h5py.File(out / "series.h5", "r") as f:
            f.visititems(lambda k, d: data.__setitem__(k, d[...]) if isinstance(d, h5py.Dataset) else None)
    return comm.bcast(data, root=0)


def stretch_scene(
    nx: int = 4,
    dt: float = 0.02,
    t_end: float = 3.0,
    scheme: str = "midpoint",
    rate: float = 1.0,
    ratio: float = 5.0,
    **model: Any,
) -> dict[str, Any]:
    """The Fig. 3 stretch-relaxation scene (defaults = paper values in tau_r units), small."""
    return {
        "geometry": {"shape": "rectangle", "nx": nx, "ny": nx},
        "model": model,
        "loading": {"type": "stretch", "rate": rate, "ratio": ratio},
        "time": {"t_end": t_end, "dt": dt, "scheme": scheme},
        "output": {"interval": 0},
    }


def load_benchmark(name: str) -> ModuleType:
    """The script ``benchmarks/<name>.py`` as a module (its tests use its cases and checks)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod
