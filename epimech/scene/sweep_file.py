"""Sweep files: one base scene and a set of points (scene keys), read and checked before a run.

A sweep file (TOML)::

    [sweep]
    name = "fig4b"                      # label; default: the file name
    scene = "../scenes/contraction_elongation.toml"   # relative to the sweep file
    set = ["solver.kind=uniform"]   # overrides for every point (as `epimech run --set`)
    ranks_per_point = 1                 # ranks per group; the world size must be a multiple
    batch_size = 0                      # uniform points per batch (0: split evenly over the groups)
    uniform_runs = false                # true: uniform points also write points/NNNN (series.h5)
    continuation = "model.betaQ"        # optional: along this grid axis, each point starts from
                                        # its neighbour's final state

and the points, one of:

    [grid]                              # the cartesian product of these values
    "model.zetaQ" = [-1.0, 0.0, 1.0]
    "loading.sigma_b" = { start = 0.01, stop = 10.0, num = 20, spacing = "log" }

    [points]                            # a list from a CSV file: a header of scene keys,
    csv = "points.csv"                  # one point per line (relative to the sweep file)

    [sample]                            # Latin-hypercube sampling of ranges
    method = "latin_hypercube"
    points = 200
    seed = 1
    [sample.ranges]
    "model.zetaQ" = { min = -1.0, max = 1.0 }
    "model.eta" = { min = 0.1, max = 10.0, spacing = "log" }

:func:`parse_sweep` checks every entry (an error names it) and loads every point's scene
(:func:`point_scenes`); :mod:`epimech.run.sweep.sweep` runs the parsed :class:`Sweep`.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech.errors import EpimechError
from epimech.scene.schema import ARRAY_SECTIONS, SCHEMA, SECTIONS, Scene, SceneError, load_scene, read_toml

SWEEP_KEYS = {"name", "scene", "set", "ranks_per_point", "batch_size", "uniform_runs", "continuation"}
RANGE_KEYS = {"start", "stop", "num", "spacing"}
SAMPLE_KEYS = {"method", "points", "seed", "ranges"}
SAMPLE_RANGE_KEYS = {"min", "max", "spacing"}
SAMPLING_METHODS = ("latin_hypercube",)
POINT_SECTIONS = ("grid", "points", "sample")
SECTION_ATTRS = {section: attr for section, attr, _ in SECTIONS}


class SweepError(EpimechError, ValueError):
    """A sweep file that cannot be run; the message names the offending entry."""


@dataclass
class Sweep:
    """A checked sweep file: the base scene, the overrides of every point, the points and their scenes."""

    name: str
    scene: Path
    overrides: list[str]
    ranks_per_point: int
    keys: list[str]
    values: list[list[Any]]  # the grid's values per key ([] for a point list or a sample)
    path: Path | None = None
    points: list[dict[str, Any]] = field(default_factory=list)
    sampling: dict[str, Any] = field(default_factory=dict)  # how the points were made (sweep.json)
    batch_size: int = 0
    uniform_runs: bool = False
    continuation: str | None = None
    scenes: list[Scene] = field(default_factory=list)  # each point's validated scene

    def point_overrides(self, i: int) -> list[str]:
        """The ``--set`` overrides of point ``i``: those of every point, then its own values."""
        return self.overrides + [f"{k}={_toml_value(v)}" for k, v in self.points[i].items()]


def _toml_value(v: Any) -> str:
    """``v`` as the value of a ``key=value`` override."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _grid_values(key: str, spec: Any) -> list[Any]:
    """The values of one [grid] entry: a list, or a range table {start, stop, num, spacing}."""
    if isinstance(spec, Mapping):
        unknown = set(spec) - RANGE_KEYS
        if unknown:
            raise SweepError(f"grid '{key}': unknown range key(s) {sorted(unknown)} (valid: {sorted(RANGE_KEYS)})")
        try:
            start, stop, num = float(spec["start"]), float(spec["stop"]), int(spec["num"])
        except KeyError as e:
            raise SweepError(f"grid '{key}': a range needs start, stop and num (missing {e})") from None
        spacing = spec.get("spacing", "linear")
        if num < 1:
            raise SweepError(f"grid '{key}': num = {num} must be >= 1")
        if spacing == "linear":
            return [float(x) for x in np.linspace(start, stop, num)]
        if spacing == "log":
            if start <= 0 or stop <= 0:
                raise SweepError(f"grid '{key}': a log range needs start, stop > 0")
            return [float(x) for x in np.geomspace(start, stop, num)]
        raise SweepError(f"grid '{key}': spacing = {spacing!r}: expected 'linear' or 'log'")
    if not isinstance(spec, list):
        raise SweepError(f"grid '{key}' must be a list of values or a range table {{start, stop, num}}")
    if not spec:
        raise SweepError(f"grid '{key}' is an empty list")
    return list(spec)


def _check_key(key: str, overrides: Sequence[str], where: str) -> None:
    """``key`` must be a scene key (``section.key``) and not also in sweep.set."""
    section, dot, name = key.partition(".")
    if not dot or section not in SCHEMA or section in ARRAY_SECTIONS or name not in SCHEMA[section]:
        raise SweepError(f"{where} key '{key}' is not a scene key (expected 'section.key' of docs/scene.md)")
    if any(o.partition("=")[0].strip() == key for o in overrides):
        raise SweepError(f"'{key}' is both in sweep.set and in the {where}")


def _grid(grid: Any, overrides: Sequence[str]) -> tuple[list[str], list[list[Any]], list[dict[str, Any]]]:
    """(keys, values per key, points) of [grid]: the cartesian product of its entries."""
    if not isinstance(grid, Mapping) or not grid:
        raise SweepError("the sweep has an empty grid: give at least one '[grid]' entry \"section.key\" = [values]")
    keys, values = [], []
    for key, spec in grid.items():
        _check_key(key, overrides, "grid")
        keys.append(key)
        values.append(_grid_values(key, spec))
    return keys, values, [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]


def _csv_value(text: str) -> Any:
    """A CSV cell as TOML would read it (numbers, booleans), else the string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _beside(path: Path | None, name: str, what: str) -> Path:
    """The file ``name`` a sweep file refers to (relative to the sweep file ``path`` unless absolute),
    which must exist; ``what`` names the entry in the error."""
    f = Path(name)
    if path is not None and not f.is_absolute():
        f = path.parent / f
    if not f.is_file():
        raise SweepError(f"{what} '{f}' does not exist")
    return f


def _csv_points(spec: Any, path: Path | None, overrides: Sequence[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """(keys, points) of [points]: the CSV file's header and one point per line."""
    if not isinstance(spec, Mapping) or set(spec) != {"csv"} or not isinstance(spec["csv"], str):
        raise SweepError("'[points]' takes one key: csv = \"file.csv\" (a header of scene keys, one point per line)")
    f = _beside(path, spec["csv"], "points.csv: file")
    with open(f, newline="") as fh:
        table = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    if len(table) < 2:
        raise SweepError(f"points.csv '{f}': needs a header of scene keys and at least one point")
    keys = [k.strip() for k in table[0]]
    for k in keys:
        _check_key(k, overrides, f"points.csv '{f.name}'")
    points = []
    for line, r in enumerate(table[1:], start=2):
        if len(r) != len(keys):
            raise SweepError(f"points.csv '{f}' line {line}: {len(r)} values for {len(keys)} keys")
        points.append({k: _csv_value(v.strip()) for k, v in zip(keys, r, strict=True)})
    return keys, points


def _sample(spec: Any, overrides: Sequence[str]) -> tuple[list[str], list[dict[str, Any]]]:
    """Latin-hypercube sampling: each range is cut into ``points`` equal strata (in log for
    spacing = "log"), each stratum used once, at a uniform random place in it (seeded)."""
    if not isinstance(spec, Mapping):
        raise SweepError("'[sample]' must be a table")
    unknown = set(spec) - SAMPLE_KEYS
    if unknown:
        raise SweepError(f"unknown key(s) {sorted(unknown)} in [sample] (valid: {sorted(SAMPLE_KEYS)})")
    method = spec.get("method")
    if method not in SAMPLING_METHODS:
        raise SweepError(f"sample.method = {method!r} is not a known sampling (known: {', '.join(SAMPLING_METHODS)})")
    n, seed = spec.get("points"), spec.get("seed", 0)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"sample.points = {n!r}: must be an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SweepError(f"sample.seed = {seed!r}: must be an integer")
    ranges = spec.get("ranges")
    if not isinstance(ranges, Mapping) or not ranges:
        raise SweepError('[sample.ranges] is empty: give "section.key" = { min = ..., max = ... }')
    rng = np.random.default_rng(seed)
    keys, columns = [], []
    for key, r in ranges.items():
        _check_key(key, overrides, "sample")
        lo, hi, log = _sample_range(key, r)
        u = (rng.permutation(n) + rng.random(n)) / n
        columns.append(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))) if log else lo + u * (hi - lo))
        keys.append(key)
    return keys, [{k: float(c[j]) for k, c in zip(keys, columns, strict=True)} for j in range(n)]


def _sample_range(key: str, r: Any) -> tuple[float, float, bool]:
    """(min, max, log spacing) of one [sample.ranges] entry, checked."""
    if not isinstance(r, Mapping):
        raise SweepError(f"sample range '{key}' must be a table {{ min = ..., max = ... }}")
    unknown = set(r) - SAMPLE_RANGE_KEYS
    if unknown:
        raise SweepError(f"sample range '{key}': unknown key(s) {sorted(unknown)} (valid: {sorted(SAMPLE_RANGE_KEYS)})")
    missing = [b for b in ("min", "max") if b not in r]
    if missing:
        raise SweepError(f"sample range '{key}' has no bound {' and '.join(missing)}: give min and max")
    lo, hi = r["min"], r["max"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (lo, hi)):
        raise SweepError(f"sample range '{key}': min and max must be finite numbers")
    if not lo < hi:
        raise SweepError(f"sample range '{key}': min = {lo} must be below max = {hi}")
    spacing = r.get("spacing", "linear")
    if spacing not in ("linear", "log"):
        raise SweepError(f"sample range '{key}': spacing = {spacing!r}: expected 'linear' or 'log'")
    if spacing == "log" and lo <= 0:
        raise SweepError(f"sample range '{key}': a log range needs min > 0")
    return float(lo), float(hi), spacing == "log"


def _options(sw: Mapping[str, Any], path: Path | None) -> tuple[Path, list[str]]:
    """The [sweep] table, checked: the base scene and the overrides of every point."""
    for k in sw:
        if k not in SWEEP_KEYS:
            raise SweepError(f"unknown key 'sweep.{k}' (valid keys: {', '.join(sorted(SWEEP_KEYS))})")
    if "scene" not in sw or not isinstance(sw["scene"], str):
        raise SweepError("'sweep.scene' (the base scene file) is required")
    base = _beside(path, sw["scene"], "sweep.scene: scene file")
    overrides = sw.get("set", [])
    if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
        raise SweepError("'sweep.set' must be a list of 'section.key=value' strings")
    for name, least in (("ranks_per_point", 1), ("batch_size", 0)):
        v = sw.get(name, least)
        if isinstance(v, bool) or not isinstance(v, int) or v < least:
            raise SweepError(f"'sweep.{name}' = {v!r}: must be an integer >= {least}")
    if not isinstance(sw.get("uniform_runs", False), bool):
        raise SweepError("'sweep.uniform_runs' must be true or false")
    return base, list(overrides)


def _points(raw: Mapping[str, Any], path: Path | None, overrides: list[str]) -> tuple[Any, ...]:
    """(keys, grid values, points, how they were made) from [grid], [points] or [sample]."""
    given = [s for s in POINT_SECTIONS if s in raw]
    if len(given) > 1:
        raise SweepError(f"the sweep gives its points twice ([{'], ['.join(given)}]): use one of them")
    if given == ["points"]:
        keys, points = _csv_points(raw["points"], path, overrides)
        return keys, [], points, {"points": dict(raw["points"])}
    if given == ["sample"]:
        keys, points = _sample(raw["sample"], overrides)
        return keys, [], points, {"sample": dict(raw["sample"])}
    keys, values, points = _grid(raw.get("grid", {}), overrides)
    return keys, values, points, {"grid": dict(zip(keys, values, strict=True))}


def parse_sweep(raw: Mapping[str, Any], path: Path | None = None) -> Sweep:
    """Validate a sweep table (see the module doc); every point's scene is loaded and checked."""
    for section in raw:
        if section not in ("sweep", *POINT_SECTIONS):
            raise SweepError(
                f"unknown section '[{section}]' in the sweep file (valid: [sweep], [grid], [points], [sample])"
            )
    sw = raw.get("sweep", {})
    if not isinstance(sw, Mapping):
        raise SweepError("'[sweep]' must be a table")
    base, overrides = _options(sw, path)
    keys, values, points, sampling = _points(raw, path, overrides)
    cont = sw.get("continuation")
    if cont is not None and ("grid" not in sampling or cont not in keys):
        raise SweepError(f"sweep.continuation = {cont!r} must be one of the [grid] keys ({', '.join(keys)})")
    name = sw.get("name") or (path.stem if path else "sweep")
    out = Sweep(str(name), base, overrides, sw.get("ranks_per_point", 1), keys, values, path, points, sampling)
    out.batch_size, out.uniform_runs, out.continuation = sw.get("batch_size", 0), sw.get("uniform_runs", False), cont
    out.scenes = point_scenes(out)
    return out


def point_scenes(sweep: Sweep) -> list[Scene]:
    """Every point's scene. The first point with each value of each key is loaded and validated as
    a scene file with its overrides (an error names that point); the others are that base scene
    with the validated values put in (``dataclasses.replace``: ~1000x cheaper than a load)."""
    raw = read_toml(sweep.scene, "scene", SweepError)
    first: dict[tuple[str, str], int] = {}
    for i, p in enumerate(sweep.points):
        for k, v in p.items():
            first.setdefault((k, repr(v)), i)
    loaded: dict[int, Scene] = {}
    for i in sorted(set(first.values())):
        try:
            loaded[i] = load_scene(sweep.scene, sweep.point_overrides(i), raw=raw)
        except SceneError as e:
            raise SweepError(f"sweep point {i} ({_label(sweep.points[i])}): {e}") from None
    base = load_scene(sweep.scene, sweep.overrides, raw=raw)
    scenes = []
    for i, p in enumerate(sweep.points):
        if i in loaded:
            scenes.append(loaded[i])
            continue
        sections: dict[str, dict[str, Any]] = {}
        for k, v in p.items():
            section, _, name = k.partition(".")
            attr = SECTION_ATTRS[section]
            sections.setdefault(attr, {})[name] = getattr(getattr(loaded[first[(k, repr(v))]], attr), name)
        changed = {attr: dataclasses.replace(getattr(base, attr), **kv) for attr, kv in sections.items()}
        scenes.append(dataclasses.replace(base, **changed, overrides=tuple(sweep.point_overrides(i))))
    return scenes


def load_sweep(path: str | Path) -> Sweep:
    """Read and check the sweep file ``path`` (:func:`parse_sweep`)."""
    p = Path(path)
    return parse_sweep(read_toml(p, "sweep", SweepError), p)


def _label(point: Mapping[str, Any]) -> str:
    """A point's values as ``key = value, ...`` (for error messages)."""
    return ", ".join(f"{k} = {v}" for k, v in point.items())
