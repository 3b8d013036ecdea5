"""Support for the figure demos (``python demos/<name>.py [--out DIR] [--quick]``).

Every figure demo writes PNG(s) and the plotted data (CSV/JSON) into DIR (default docs/figures);
``--quick`` uses coarse grids so that it finishes well under a minute.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import _dolfinx  # noqa: F401
from mpi4py import MPI

from .sweep import Sweep, parse_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "demos" / "scenes"


def figure_args(description: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "figures", help="output directory (default docs/figures)")
    p.add_argument("--quick", action="store_true", help="coarse grids, well under a minute")
    a = p.parse_args()
    if MPI.COMM_WORLD.rank == 0:
        a.out.mkdir(parents=True, exist_ok=True)
    return a


def sweep_rows(scene: str, overrides: Sequence[str], grid: Mapping[str, Any], name: str,
               comm: MPI.Comm = MPI.COMM_WORLD) -> list[dict[str, Any]]:
    """Run a sweep of ``demos/scenes/<scene>`` into a temporary directory; the rows on every rank."""
    raw = {"sweep": {"name": name, "scene": str(SCENES / scene), "set": list(overrides)}, "grid": dict(grid)}
    sweep: Sweep = parse_sweep(raw)
    tmp = comm.bcast(tempfile.mkdtemp(prefix=f"epimech-{name}-") if comm.rank == 0 else None, root=0)
    return run_sweep(sweep, Path(tmp) / "sweep", comm, progress=False)


def save_json(path: Path, data: Any) -> None:
    def conv(x: Any) -> Any:
        if isinstance(x, np.ndarray):
            return x.tolist()
        if isinstance(x, (np.floating, np.integer)):
            return x.item()
        raise TypeError(type(x))

    if MPI.COMM_WORLD.rank == 0:
        path.write_text(json.dumps(data, indent=1, default=conv) + "\n")


def save_csv(path: Path, columns: Mapping[str, Sequence[float]]) -> None:
    if MPI.COMM_WORLD.rank == 0:
        keys = list(columns)
        arr = np.column_stack([np.asarray(columns[k], dtype=float) for k in keys])
        np.savetxt(path, arr, delimiter=",", header=",".join(keys), comments="")
