"""Data of the worked example of docs/experiments.md: a segmented image and a measured curve.

    .venv/bin/python demos/experiments/make_data.py [--out results/experiments]

- OUT/cells.tif: a 16-bit label image (0 = background) of two hexagonal packings side by side,
  the left one stretched by 1.4 along x, the right one by 1.25 along y (epimech.experiments.synthetic),
  400 pixels per cell, with a hole of background; at --pixel-size 0.05 a cell has unit area.
- OUT/relaxation.csv: c(t) in seconds of a tissue stretched along x at 1e-3 /s to twice its length
  (t_stop = ln 2 / 1e-3 = 693 s), then held, sampled every 100 s to 6000 s with Gaussian noise of
  standard deviation 0.01 (column sigma_c). It is the reduced equation Eq. 18 integrated by scipy
  (epimech.analysis.closed_forms.stretch_c) with Gamma(0) = 0.5 and eta1 = 1000, so
  tau_r = eta1 / (2 Gamma(0)) = 1e3 s (paper Fig. 3), nu1 = 0.1: the truth a fit should recover.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from epimech.analysis.closed_forms import stretch_c
from epimech.experiments.synthetic import stretched_hexagons

#: The measured tissue (stress unit: Gamma(0) = 0.5; time unit: s).
TRUTH = {"M0": 1.0 / math.pi, "gamma0": 0.1128379167095513, "kappa0": 0.0636619772367581, "eta1": 1000.0, "nu1": 0.1}
RATE, RATIO, NOISE = 1e-3, 2.0, 0.01


def _centre_x(labels: np.ndarray) -> np.ndarray:
    """x (column) of each label's pixel centroid, by label."""
    cols = np.broadcast_to(np.arange(labels.shape[1]), labels.shape)
    return np.bincount(labels.ravel(), cols.ravel()) / np.maximum(np.bincount(labels.ravel()), 1)


def label_image(shape: tuple[int, int] = (480, 600), cell_px: float = 400.0) -> np.ndarray:
    """Cells centred left of the middle from a packing stretched along x, right of it from one
    stretched along y (whole cells: background where neither has its centre); a background hole."""
    H, W = shape
    left = stretched_hexagons(shape, cell_px, 1.4, 0.0)
    right = stretched_hexagons(shape, cell_px, 1.25, math.pi / 2)
    in_left = _centre_x(left)[left] < W / 2
    in_right = _centre_x(right)[right] >= W / 2
    labels = np.where(in_left, left, np.where(in_right, right + left.max(), 0))
    labels[H // 2 - 30 : H // 2 + 30, W // 2 - 100 : W // 2 - 20] = 0
    _, compact = np.unique(labels, return_inverse=True)  # labels 0, 1, 2, ... (0 stays the background)
    return compact.reshape(shape).astype(np.uint16)


def relaxation_curve(seed: int = 2017) -> np.ndarray:
    """(t, c, sigma_c) rows: the stretch and the relaxation, every 100 s."""
    t = np.arange(0.0, 6000.0 + 1.0, 100.0)
    c = stretch_c(t, TRUTH, RATE, RATIO) + np.random.default_rng(seed).normal(0.0, NOISE, len(t))
    return np.column_stack([t, c, np.full_like(t, NOISE)])


def main() -> None:
    import tifffile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/experiments"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(args.out / "cells.tif", label_image())
    np.savetxt(args.out / "relaxation.csv", relaxation_curve(), delimiter=",", header="t,c,sigma_c", comments="")
    print(f"wrote {args.out / 'cells.tif'} and {args.out / 'relaxation.csv'}")


if __name__ == "__main__":
    main()
