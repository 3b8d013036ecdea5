"""Helpers to run small scenes inside tests and read their outputs."""

from __future__ import annotations

import ast
import importlib.util
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

import h5py
import numpy as np
import pytest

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


@contextmanager
def expression_operations() -> Iterator[list[tuple[type, ...]]]:
    """While active, the operand types of every operation (an operator or a function call) that the
    scene expressions' evaluator applies: the work an expression costs at load time. An operation on
    Python ints fails the test before it is applied (exact integer arithmetic is unbounded work:
    9**9**9 has 3.7e8 digits)."""
    from epimech.scene import expressions

    seen: list[tuple[type, ...]] = []
    apply = expressions._Evaluator.apply

    def counted(self: Any, f: Any, args: list[Any], what: str) -> Any:
        seen.append(tuple(type(a) for a in args))
        if any(type(a) is int for a in args):
            raise AssertionError(f"{what}: evaluated on Python ints")
        return apply(self, f, args, what)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(expressions._Evaluator, "apply", counted)
        yield seen


def operation_nodes(text: str) -> int:
    """The operators and calls in an expression (what one evaluation applies at most)."""
    return sum(isinstance(n, ast.BinOp | ast.UnaryOp | ast.Call) for n in ast.walk(ast.parse(text, mode="eval")))
