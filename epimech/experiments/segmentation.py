"""``epimech shapes``: a label image to a cell table, a stress map and an initial shape field.

Writes into DIR: ``cells.csv`` (one row per cell, :data:`~epimech.experiments.cell_shapes.COLUMNS`),
``shapes.png`` (:mod:`~epimech.experiments.shape_maps`), ``shape_field.h5``
(:mod:`~epimech.experiments.shape_field`, read by ``[initial] M = "file"``) and ``shapes.json``
(the inputs, cell counts, the area-weighted mean M with its c and theta, the box grid).
Everything is read and computed before DIR is created: bad input loses no earlier output.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epimech.experiments.cell_shapes import CellTable, cell_table, measure_cells, write_cells_csv
from epimech.experiments.cell_stress import ShapeStress
from epimech.experiments.label_image import check_pixel_size, read_label_image
from epimech.experiments.shape_field import ShapeField, box_averages, mean_shape, write_shape_field
from epimech.experiments.shape_maps import plot_shapes
from epimech.run.output.writers import prepare_directory, write_json
from epimech.scene import Scene, load_scene

from mpi4py import MPI

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Segmentation:
    """A measured label image: its labels, pixel size, cell table and box-averaged field."""

    labels: np.ndarray
    pixel_size: float
    table: CellTable
    field: ShapeField
    mean: dict[str, Any]

    @property
    def extent(self) -> tuple[float, float]:
        H, W = self.labels.shape
        return W * self.pixel_size, H * self.pixel_size

    def summary(self) -> dict[str, Any]:
        g = self.table.geometry
        return {
            "cells": len(g.ids),
            "flagged": int(np.sum(g.flagged)),
            "flags": {w: int(sum(w in r.split("+") for r in g.reason)) for w in ("border", "background", "small")},
            "extent": list(self.extent),
            **self.mean,
            "mean_cell_area": float(np.mean(g.area[~g.flagged])),
            "boxes": len(self.field.points),
            "box": list(self.field.box),
        }


def segment(labels: np.ndarray, pixel_size: float, scene: Scene, box: float | None = None) -> Segmentation:
    """Measure every cell of ``labels`` and average the usable ones on boxes (no file written)."""
    s = check_pixel_size(pixel_size)
    geometry = measure_cells(labels, s)
    stress = ShapeStress(scene.model)
    table = cell_table(geometry, stress)
    H, W = labels.shape
    M = mean_shape(geometry)
    m = stress(M[None])
    mean = {
        "mean_M": M.tolist(),
        "mean_c": float(m["c"][0]),
        "mean_theta": float(m["theta"][0]),
        "mean_sigma": m["sigma"][0].tolist(),
        "mean_pressure": float(m["pressure"][0]),
    }
    return Segmentation(labels, s, table, box_averages(geometry, (W * s, H * s), box), mean)


def write_segmentation(seg: Segmentation, out: Path, inputs: dict[str, Any]) -> dict[str, Any]:
    """cells.csv, shape_field.h5, shapes.json and shapes.png in ``out`` (which exists)."""
    write_cells_csv(seg.table, out / "cells.csv")
    write_shape_field(seg.field, out / "shape_field.h5")
    summary = {**inputs, **seg.summary()}
    write_json(out / "shapes.json", summary, MPI.COMM_SELF)
    name = Path(str(inputs.get("image", ""))).name
    plot_shapes(seg.labels, seg.table, seg.pixel_size, out / "shapes.png", title=name)
    return summary


def run_shapes(
    image: Path,
    out: Path,
    *,
    pixel_size: float = 1.0,
    scene_path: Path | None = None,
    overrides: tuple[str, ...] = (),
    box: float | None = None,
    force: bool = False,
) -> dict[str, Any]:
    """Read, measure and write (see the module doc); serial, rank 0's work under MPI is the caller's."""
    scene = load_scene(scene_path, overrides) if scene_path is not None else load_scene(raw={}, overrides=overrides)
    seg = segment(read_label_image(image), pixel_size, scene, box)
    prepare_directory(out, MPI.COMM_SELF, force, marker="cells.csv")
    inputs = {"image": str(image), "pixel_size": seg.pixel_size, "scene": str(scene_path) if scene_path else None}
    summary = write_segmentation(seg, out, inputs)
    log.info(
        "%d cells (%d flagged), mean c %.4g, theta %.4g; %d boxes of %.3g x %.3g",
        summary["cells"],
        summary["flagged"],
        summary["mean_c"],
        summary["mean_theta"],
        summary["boxes"],
        *seg.field.box,
    )
    return summary
