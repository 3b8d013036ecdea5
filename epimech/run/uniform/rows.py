"""What a uniform batch's points write: series.h5 rows of their steps and a sweep's final row.

The diagnostics (sigma, D_r, entropy production, c, c Theta) of many steps are evaluated by one
call of the compiled diagnostics kernel over their rows of inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from epimech.discretisation.diagnostics import ShapeCheck
from epimech.discretisation.uniform_step import to_tensor
from epimech.run.output.writers import mean_angle, state_row
from epimech.run.uniform.batch import FAILED, PointHistory, UniformBatch

DIAGNOSTICS = ("sigma", "Dr", "entropy_production", "c", "elongation")


def diagnostics(batch: UniformBatch, inputs: np.ndarray) -> dict[str, np.ndarray]:
    """sigma, D_r, entropy production, c and c Theta for rows of inputs (as the batch's inputs)."""
    diag = batch.problem.exprs[1].batch(inputs.shape[0])
    for name, col in batch.batch.columns.items():
        diag.inputs[:, diag.columns[name]] = inputs[:, col]
    return {k: diag.evaluate(k) for k in DIAGNOSTICS}


def final_rows(batch: UniformBatch) -> list[dict[str, Any]]:
    """Each point's last series row (as series.h5's last line), with its status, error and counts."""
    d = diagnostics(batch, batch.last_inputs)
    u = batch.last_inputs[:, batch.batch.columns["u"]]
    nan22 = np.full((2, 2), np.nan)
    rows = []
    for i in range(batch.n):
        solved = bool(batch.solved[i])
        rows.append(
            {
                "status": "failed" if batch.status[i] == FAILED else "completed",
                "error": batch.errors[i],
                "t": float(batch.last[i, 0]),
                "steps": int(batch.steps[i]),
                "newton_iterations": int(batch.row_iterations[i]),
                "c": float(d["c"][i]),
                "theta": mean_angle(d["elongation"][i]),
                "M": to_tensor(u[i, :3]),
                "grad_v": u[i, 3:7].reshape(2, 2) if solved else nan22,
                "sigma": d["sigma"][i] if solved else nan22,
            }
        )
    return rows


def series_rows(batch: UniformBatch, i: int, *, first: bool = True) -> list[dict[str, Any]]:
    """series.h5 rows of point i's steps recorded since the last call (``record=True``), from t = 0's
    row if ``first``."""
    hist = batch.take_history(i)
    initial = [(batch.initial_inputs[i], (0.0, 0.0, 0.0, 0, 0, float(batch.initial_area[i])))] if first else []
    return history_rows(batch, initial, hist)


def history_rows(
    batch: UniformBatch, initial: list[tuple[np.ndarray, tuple]], hist: PointHistory
) -> list[dict[str, Any]]:
    """series.h5 rows of ``initial`` (inputs, (t, dt, t_eval, its, cuts, area)) and recorded steps."""
    meta = [m for _, m in initial]
    meta += list(zip(hist.t, hist.dt, hist.t_eval, hist.iterations, hist.cutbacks, hist.area, strict=True))
    if not meta:
        return []
    rows_in = np.vstack([r[None] for r, _ in initial] + [r[None] for r in hist.inputs])
    d = diagnostics(batch, rows_in)
    u = rows_in[:, batch.batch.columns["u"]]
    m = u[:, :3]
    finite = np.isfinite(m).all(axis=1)
    M = np.stack([m[:, 0], m[:, 1], m[:, 1], m[:, 2]], axis=1).reshape(-1, 2, 2)
    lam = np.full(len(m), -np.inf)
    lam[finite] = np.linalg.eigvalsh(M[finite]).min(axis=1)
    det = m[:, 0] * m[:, 2] - m[:, 1] ** 2
    rows = []
    for k, (t, dt, t_eval, its, cuts, area) in enumerate(meta):
        step = None
        if k >= len(initial):
            step = {
                "grad_v": u[k, 3:7].reshape(2, 2),
                "sigma": d["sigma"][k],
                "Dr": d["Dr"][k],
                "entropy_production": d["entropy_production"][k],
            }
        shape = ShapeCheck(float(lam[k]), np.zeros(2), float(det[k]), float(det[k]), bool(finite[k]))
        c, cT = d["c"][k], d["elongation"][k]
        rows.append(state_row(t, dt, t_eval, its, cuts, c=c, elongation=cT, M=M[k], step=step, area=area, shape=shape))
    return rows
