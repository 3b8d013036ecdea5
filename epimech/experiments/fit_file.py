"""Fit files: a scene, measured curves and the scene keys to fit, validated before any run.

::

    [fit]
    scene = "scene.toml"                     # relative to FIT.toml
    set = ["solver.kind=\\"uniform\\""]    # optional: overrides for every evaluation (--set syntax)
    data = "data.csv"                        # relative to FIT.toml; header row; a column t and one per observable
    observables = ["c"]                      # series.h5 names (epimech.experiments.observables)

    [fit.parameters]
    "model.eta1" = { initial = 1.0, min = 0.1, max = 10.0 }   # any numeric scene key

Optional data columns ``sigma_<observable>`` give per-point uncertainties (> 0). Every problem is a
named error: :class:`FitFileError` (the file), :class:`UnknownKeyError` (a parameter that is not
a numeric scene key), :class:`BoundsError` (min >= max, bounds that exclude the initial value, a
bound the scene rejects), :class:`FitDataError` (a missing column, NaN, unsorted or repeated t,
fewer points than parameters), :class:`TimeRangeError` (t outside [0, time.t_end] of the scene),
:class:`~epimech.experiments.observables.UnknownObservableError`.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epimech.errors import EpimechError
from epimech.experiments.observables import Observable, parse_observables
from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA, Scene, SceneError, load_scene, read_toml

FIT_KEYS = {"scene", "set", "data", "observables", "parameters"}
PARAMETER_KEYS = {"initial", "min", "max"}


class FitFileError(EpimechError, ValueError):
    """A fit file that cannot be used; the message names the entry."""


class UnknownKeyError(FitFileError):
    """A fit parameter that is not a numeric scene key."""


class BoundsError(FitFileError):
    """Bounds of a fit parameter that are inverted, exclude the initial value, or are not physical."""


class FitDataError(FitFileError):
    """Data that cannot be fitted: a missing column, NaN, unsorted or repeated t, too few points."""


class TimeRangeError(FitDataError):
    """A data time outside the run, [0, time.t_end]."""


@dataclass(frozen=True)
class Parameter:
    """A fitted scene key with its initial value and bounds."""

    key: str
    initial: float
    min: float
    max: float


@dataclass(frozen=True)
class FitData:
    """Times (n,), values (n, k) and uncertainties (n, k; NaN where to be estimated) of k observables."""

    t: np.ndarray
    y: np.ndarray
    sigma: np.ndarray

    @property
    def given_sigma(self) -> np.ndarray:
        """(k,) whether the data give the uncertainties of each observable."""
        return np.all(np.isfinite(self.sigma), axis=0)


@dataclass(frozen=True)
class FitSpec:
    """A validated fit file."""

    scene: Path
    overrides: tuple[str, ...]
    data_path: Path
    observables: tuple[Observable, ...]
    parameters: tuple[Parameter, ...]
    data: FitData
    t_end: float
    scene_table: Mapping[str, Any]  # the scene file's table, read once: every evaluation starts from it
    path: Path | None = None

    def load_scene(self, overrides: Sequence[str]) -> Scene:
        """The fitted scene with ``overrides`` (after the fit file's ``fit.set``)."""
        return load_scene(self.scene, [*self.overrides, *overrides], raw=self.scene_table)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(p.key for p in self.parameters)

    def parameter_overrides(self, x: Sequence[float] | np.ndarray) -> list[str]:
        """``--set`` overrides that put the values ``x`` into the scene."""
        return [f"{p.key}={float(v)!r}" for p, v in zip(self.parameters, x, strict=True)]


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise BoundsError(f"{where} = {v!r}: a finite number")
    return float(v)


def _is_numeric_key(key: str) -> bool:
    section, dot, name = key.partition(".")
    if not dot or section not in SCHEMA or section in ARRAY_SECTIONS or name not in SCHEMA[section]:
        return False
    types = SCHEMA[section][name].types
    return float in types or (int in types and bool not in types)


def parse_parameters(
    table: Any, scene: Path, overrides: Sequence[str], raw: Mapping[str, Any]
) -> tuple[Parameter, ...]:
    """The ``[fit.parameters]`` table; each key numeric, each (min, initial, max) ordered and physical."""
    if not isinstance(table, Mapping) or not table:
        raise FitFileError('[fit.parameters] is missing or empty: give "section.key" = { initial, min, max }')
    out = []
    set_keys = {o.partition("=")[0].strip() for o in overrides}
    for key, spec in table.items():
        where = f'fit.parameters."{key}"'
        if not _is_numeric_key(key):
            raise UnknownKeyError(f"{where}: not a numeric scene key (expected 'section.key' of docs/scene.md)")
        if key in set_keys:
            raise UnknownKeyError(f"{where} is also set in fit.set")
        if not isinstance(spec, Mapping) or set(spec) != PARAMETER_KEYS:
            raise BoundsError(f"{where} must be {{ initial = ..., min = ..., max = ... }}, got {spec!r}")
        p = Parameter(key, *(_number(f"{where}.{k}", spec[k]) for k in ("initial", "min", "max")))
        if not p.min < p.max:
            raise BoundsError(f"{where}: min = {p.min} must be < max = {p.max}")
        if not p.min <= p.initial <= p.max:
            raise BoundsError(f"{where}: the bounds [{p.min}, {p.max}] exclude the initial value {p.initial}")
        for label, v in (("min", p.min), ("initial", p.initial), ("max", p.max)):
            try:
                load_scene(scene, [*overrides, f"{key}={v!r}"], raw=raw)
            except SceneError as e:
                raise BoundsError(f"{where}.{label} = {v}: the scene rejects it: {e}") from None
        out.append(p)
    return tuple(out)


def _column(rows: list[dict[str, str]], name: str, path: Path) -> np.ndarray:
    values = []
    for i, r in enumerate(rows):
        text = (r.get(name) or "").strip()
        try:
            v = float(text)
        except ValueError:
            raise FitDataError(f"'{path}' row {i + 2}, column '{name}': {text!r} is not a number") from None
        if not np.isfinite(v):
            raise FitDataError(f"'{path}' row {i + 2}, column '{name}' is {text} (NaN/Inf): remove the row")
        values.append(v)
    return np.asarray(values)


def read_data(path: Path, observables: Sequence[Observable]) -> FitData:
    """The CSV ``path``: column t, one column per observable, optional sigma_<observable>."""
    if not path.is_file():
        raise FitDataError(f"data file '{path}' does not exist")
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        header = [h.strip() for h in (reader.fieldnames or [])]
    rows = [{(k or "").strip(): v for k, v in r.items()} for r in rows]
    for need in ("t", *(o.name for o in observables)):
        if need not in header:
            raise FitDataError(f"data file '{path}' has no column '{need}' (columns: {header})")
    if not rows:
        raise FitDataError(f"data file '{path}' has a header but no rows")
    t = _column(rows, "t", path)
    dt = np.diff(t)
    if np.any(dt == 0):
        i = int(np.flatnonzero(dt == 0)[0])
        raise FitDataError(f"data file '{path}': t = {t[i]} is repeated (rows {i + 2}, {i + 3})")
    if np.any(dt < 0):
        i = int(np.flatnonzero(dt < 0)[0])
        raise FitDataError(f"data file '{path}': t is not sorted (t = {t[i]} then {t[i + 1]}, rows {i + 2}, {i + 3})")
    y = np.column_stack([_column(rows, o.name, path) for o in observables])
    sigma = np.full_like(y, np.nan)
    for j, o in enumerate(observables):
        if f"sigma_{o.name}" in header:
            s = _column(rows, f"sigma_{o.name}", path)
            if np.any(s <= 0):
                raise FitDataError(f"data file '{path}': column 'sigma_{o.name}' has values <= 0")
            sigma[:, j] = s
    return FitData(t, y, sigma)


def check_times(data: FitData, t_end: float, path: Path) -> None:
    bad = data.t[(data.t < 0) | (data.t > t_end * (1 + 1e-12))]
    if len(bad):
        raise TimeRangeError(
            f"data file '{path}': t = {bad[0]} is outside the run [0, time.t_end = {t_end}] "
            f"({len(bad)} time(s)); extend time.t_end or drop those rows"
        )


def _relative(base: Path | None, text: Any, what: str) -> Path:
    if not isinstance(text, str) or not text:
        raise FitFileError(f"'fit.{what}' (a file path, relative to the fit file) is required")
    p = Path(text)
    return p if p.is_absolute() or base is None else base.parent / p


def parse_fit(raw: Mapping[str, Any], path: Path | None = None) -> FitSpec:
    """Validate a fit table (see the module doc); the data are read and checked against the scene."""
    unknown = set(raw) - {"fit"}
    if unknown or not isinstance(raw.get("fit"), Mapping):
        raise FitFileError(f"a fit file has one table [fit] (found: {sorted(raw)})")
    fit = raw["fit"]
    for k in fit:
        if k not in FIT_KEYS:
            raise FitFileError(f"unknown key 'fit.{k}' (valid keys: {', '.join(sorted(FIT_KEYS))})")
    scene = _relative(path, fit.get("scene"), "scene")
    overrides = fit.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise FitFileError("'fit.set' must be a list of 'section.key=value' strings")
    try:
        raw_scene = read_toml(scene, "scene", SceneError)
        base = load_scene(scene, overrides, raw=raw_scene)
    except SceneError as e:
        raise FitFileError(f"fit.scene '{scene}': {e}") from None
    names = fit.get("observables")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise FitFileError("'fit.observables' must be a list of series.h5 names, e.g. [\"c\"]")
    observables = parse_observables(names)
    parameters = parse_parameters(fit.get("parameters"), scene, overrides, raw_scene)
    data_path = _relative(path, fit.get("data"), "data")
    data = read_data(data_path, observables)
    check_times(data, base.time.t_end, data_path)
    n, p = data.y.size, len(parameters)
    if n < p:
        raise FitDataError(
            f"data file '{data_path}': {n} data point(s) for {p} parameters: fewer points than parameters"
        )
    if n == p and not np.all(data.given_sigma):
        raise FitDataError(
            f"data file '{data_path}': {n} points for {p} parameters leave no residual to estimate the "
            "uncertainties from: give sigma_<observable> columns or more points"
        )
    return FitSpec(scene, tuple(overrides), data_path, observables, parameters, data, base.time.t_end, raw_scene, path)


def load_fit(path: str | Path) -> FitSpec:
    p = Path(path)
    return parse_fit(read_toml(p, "fit", FitFileError), p)
