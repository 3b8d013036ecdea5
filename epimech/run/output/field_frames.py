"""Reading ``fields.xdmf`` back (the layout :class:`epimech.run.output.writers.FieldWriter` writes): the
output times, and one output as arrays, without DOLFINx or ParaView (h5py and the XML only).

Vectors come back as (n, 2), 2x2 tensors as (n, 2, 2) (DOLFINx pads them to 3 and 9 components),
scalars as (n,).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from epimech.errors import EpimechError


class FieldsFileError(EpimechError, ValueError):
    """A fields.xdmf that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class Frame:
    """One output: time, mesh (points (n, 2), triangles (m, 3)) and the fields on it."""

    t: float
    points: np.ndarray
    cells: np.ndarray
    point_data: dict[str, np.ndarray]
    cell_data: dict[str, np.ndarray]


def output_grids(path: Path) -> list[ET.Element]:
    """The grids of the temporal collection of ``path``, in time order."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise FieldsFileError(f"cannot read '{path}': {e}") from None
    grids = [g for g in root.iter("Grid") if g.get("GridType", "Uniform") == "Uniform" and g.find("Time") is not None]
    if not grids:
        raise FieldsFileError(f"'{path}' holds no output (no grid with a Time)")
    return grids


def grid_time(grid: ET.Element) -> float:
    stamp = grid.find("Time")
    assert stamp is not None, "output_grids keeps grids with a Time"
    return float(stamp.attrib["Value"])


def output_times(path: Path) -> list[float]:
    return [grid_time(g) for g in output_grids(path)]


def _data(path: Path, item: ET.Element | None) -> np.ndarray:
    if item is None or not item.text:
        raise FieldsFileError(f"'{path}': an element without its DataItem")
    file, _, dset = item.text.strip().partition(":")
    try:
        with h5py.File(path.parent / file, "r") as f:
            return np.asarray(f[dset][...])
    except (OSError, KeyError) as e:
        raise FieldsFileError(f"'{path}': cannot read {item.text.strip()}: {e}") from None


def _shaped(a: np.ndarray) -> np.ndarray:
    """Scalars (n,), vectors (n, 2), 2x2 tensors (n, 2, 2) from DOLFINx's padded columns."""
    if a.ndim == 1 or a.shape[1] == 1:
        return a.reshape(-1)
    if a.shape[1] == 9:
        return a.reshape(-1, 3, 3)[:, :2, :2]
    if a.shape[1] == 4:
        return a.reshape(-1, 2, 2)
    return a[:, :2]


def read_frame(path: Path, time: float | None = None) -> Frame:
    """The output of ``path`` nearest to ``time`` (None: the last one)."""
    grids = output_grids(path)
    times = np.array([grid_time(g) for g in grids])
    grid = grids[-1 if time is None else int(np.argmin(np.abs(times - time)))]
    topo, geom = grid.find("Topology"), grid.find("Geometry")
    if topo is None or geom is None:
        raise FieldsFileError(f"'{path}': output grid '{grid.get('Name')}' has no Topology/Geometry")
    data: dict[str, dict[str, np.ndarray]] = {"Node": {}, "Cell": {}}
    for attr in grid.findall("Attribute"):
        data[attr.get("Center", "Node")][attr.attrib["Name"]] = _shaped(_data(path, attr.find("DataItem")))
    return Frame(
        t=grid_time(grid),
        points=_data(path, geom.find("DataItem"))[:, :2],
        cells=_data(path, topo.find("DataItem")).astype(np.int64),
        point_data=data["Node"],
        cell_data=data["Cell"],
    )


def largest_norm(path: Path, name: str) -> float:
    """The largest |value| of the array ``name`` over every output of ``path`` (0 if it has none)."""
    top = 0.0
    for grid in output_grids(path):
        attr = grid.find(f"Attribute[@Name='{name}']")
        if attr is not None:
            a = _data(path, attr.find("DataItem"))
            top = max(top, float(np.max(np.linalg.norm(a.reshape(len(a), -1), axis=1), initial=0.0)))
    return top
