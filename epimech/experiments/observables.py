"""What a fit compares with data: series.h5 quantities by name, one number per time.

A name is a scalar dataset of series.h5 (``c``, ``theta``, ``area``, ``entropy_production``, ...),
or a component ``_xx``, ``_xy``, ``_yx``, ``_yy`` of a tensor dataset (``sigma_xx``, ``grad_v_xx``,
``M_yy``, ``elongation_xy``, ``Dr_xx``), optionally inside a region group of a mesh with named
regions (``regions/<name>/c``, ``regions/<name>/sigma_xx``; the README's output contract).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from epimech.errors import EpimechError

#: series.h5 datasets with one number per row (the output contract), and those with a 2x2 tensor.
SCALARS = ("c", "theta", "area", "entropy_production", "min_eig_M", "det_M_min", "det_M_max")
TENSORS = ("M", "grad_v", "sigma", "elongation", "Dr")
REGION_SCALARS = ("area", "c", "theta")
REGION_TENSORS = ("elongation", "sigma", "Dr")
COMPONENTS = {"xx": (0, 0), "xy": (0, 1), "yx": (1, 0), "yy": (1, 1)}


class UnknownObservableError(EpimechError, ValueError):
    """An observable that series.h5 does not have; the message lists the valid names."""


@dataclass(frozen=True)
class Observable:
    """A series.h5 dataset and, for a tensor, the component (i, j)."""

    name: str
    dataset: str
    component: tuple[int, int] | None = None

    def values(self, series: Mapping[str, np.ndarray], rows: np.ndarray) -> np.ndarray:
        """The observable at the given rows of a series (dataset path -> array)."""
        if self.dataset not in series:
            have = sorted({k.split("/")[1] for k in series if k.startswith("regions/")})
            raise UnknownObservableError(
                f"observable '{self.name}': the run's series.h5 has no '{self.dataset}' "
                f"(regions of this mesh: {have or 'none'})"
            )
        a = np.asarray(series[self.dataset])[rows]
        return a if self.component is None else a[:, self.component[0], self.component[1]]


def _valid_names() -> str:
    tensors = ", ".join(f"{t}_xx" for t in TENSORS)
    return f"{', '.join(SCALARS)}, {tensors} (_xy, _yx, _yy), regions/<name>/<c, theta, area, sigma_xx, ...>"


def parse_observable(name: str) -> Observable:
    """The :class:`Observable` of ``name``, or :class:`UnknownObservableError`."""
    prefix, base = "", name
    scalars: tuple[str, ...] = SCALARS
    tensors: tuple[str, ...] = TENSORS
    if name.startswith("regions/"):
        parts = name.split("/")
        if len(parts) != 3 or not parts[1]:
            raise UnknownObservableError(f"observable '{name}': expected regions/<name>/<quantity>")
        prefix, base = f"regions/{parts[1]}/", parts[2]
        scalars, tensors = REGION_SCALARS, REGION_TENSORS
    if base in scalars:
        return Observable(name, prefix + base)
    head, _, comp = base.rpartition("_")
    if head in tensors and comp in COMPONENTS:
        return Observable(name, prefix + head, COMPONENTS[comp])
    raise UnknownObservableError(f"unknown observable '{name}' (valid: {_valid_names()})")


def parse_observables(names: Sequence[str]) -> tuple[Observable, ...]:
    if not names:
        raise UnknownObservableError("fit.observables is empty: name at least one series.h5 quantity")
    if len(set(names)) != len(names):
        raise UnknownObservableError(f"fit.observables lists a name twice: {list(names)}")
    return tuple(parse_observable(n) for n in names)
