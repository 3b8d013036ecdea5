"""Uniform scenes run in memory, for fitting: no directory, the series returned as arrays.

    from epimech.run.uniform.memory import run_uniform, uniform_series
    out = run_uniform("demos/scenes/stretch_relaxation.toml", ["model.eta=3.0"], times=[0.5, 1.0, 2.0])
    out["series"]["c"]          # c at those times (linear between the steps); out["status"], out["error"]
    outs = uniform_series([scene_a, scene_b, ...], times)   # many parameter sets: one batch per structure

Every scene runs exactly as ``epimech run`` would run it with ``solver.kind = "uniform"``
(:class:`epimech.run.uniform.batch.UniformBatch`, the same steps, the same series.h5 columns). Scenes of
one :func:`epimech.run.uniform.batch.batch_key` are integrated together; pass one ``problems`` dict to
successive calls (a fit's iterations) to compile each structure once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epimech.discretisation.uniform_step import UniformProblem
from epimech.run.stepping.loop import SimulationError
from epimech.run.uniform.batch import FAILED, UniformBatch, batch_key
from epimech.run.uniform.rows import series_rows
from epimech.scene.schema import Scene, load_scene


def columns(rows: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """series.h5-like columns (arrays over the rows) of a list of series rows."""
    return {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}


def at_times(series: dict[str, np.ndarray], times: Sequence[float]) -> dict[str, np.ndarray]:
    """Every column at ``times``, linear between the steps; NaN outside [0, t_final]."""
    t = series["t"]
    ts = np.asarray(times, dtype=float)
    out = {"t": ts}
    for k, col in series.items():
        if k == "t":
            continue
        flat = col.reshape(len(t), -1).astype(float)
        vals = np.stack([np.interp(ts, t, flat[:, j], left=np.nan, right=np.nan) for j in range(flat.shape[1])], 1)
        out[k] = vals.reshape((len(ts), *col.shape[1:]))
    return out


def uniform_series(
    scenes: Sequence[Scene],
    times: Sequence[float] | None = None,
    problems: dict[tuple, UniformProblem] | None = None,
) -> list[dict[str, Any]]:
    """Run uniform scenes in memory; per scene {"status", "error", "series"}: the series columns
    (all steps, or at ``times``). A failed scene has its series up to the failure and its error."""
    groups: dict[tuple, list[int]] = {}
    for i, s in enumerate(scenes):
        key = batch_key(s)
        if key is None:
            raise SimulationError(
                f"scene {i} ({s.name}) cannot run in memory as a uniform field: it needs solver.kind = "
                "'uniform', initial.M = 'isotropic', a loading "
                "with a uniform solution and numbers for the coefficients"
            )
        groups.setdefault(key, []).append(i)
    cache = problems if problems is not None else {}
    out: list[dict[str, Any]] = [{} for _ in scenes]
    for idx in groups.values():
        batch = UniformBatch([scenes[i] for i in idx], cache, record=True).run()
        for j, i in enumerate(idx):
            series = columns(series_rows(batch, j))
            out[i] = {
                "status": "failed" if batch.status[j] == FAILED else "completed",
                "error": batch.errors[j],
                "series": at_times(series, times) if times is not None else series,
            }
    return out


def run_uniform(
    path: str | Path,
    overrides: Sequence[str] = (),
    times: Sequence[float] | None = None,
    problems: dict[tuple, UniformProblem] | None = None,
) -> dict[str, Any]:
    """One scene file with overrides (``solver.kind=uniform`` is added), in memory."""
    scene = load_scene(path, ["solver.kind=uniform", *overrides])
    return uniform_series([scene], times, problems)[0]
