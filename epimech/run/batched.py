"""Many uniform scenes of one structure integrated together: one vectorised implicit system.

The scenes of a batch share what the compiled uniform problem depends on
(:meth:`epimech.run.uniform_problem.HomogeneousProblem.structure`: loading type, energy, active
coefficients), the time scheme and the Newton tolerance; everything else (coefficient values,
signal angle, loading constants, dt, t_end, breakpoints, steady_tol, max_cutbacks) is per point.
Each point's inputs are one row of a :class:`epimech.physics.pointwise.PointBatch`; one call of
its C Newton solves the step of every active point with the same compiled UFL residual and
Jacobian as the single-point run.

Every point follows exactly the step control of a single run (:class:`epimech.run.step_control.
FixedStepControl`): its own t and dt, dt/2 after a failed Newton solve (at most max_cutbacks
times in a row), growth back by 2x, breakpoints hit exactly, BDF2 restarted there, the
positive-definiteness check after each step and the steady-state test of ``time.steady_tol``. A
point that fails is recorded with the error a single run would raise; the others go on. So
each point equals its single-point run (to the Newton tolerance: the dense solve here is not
LAPACK's, the iterates agree to round-off). Adaptive step control (``time.adaptive``) is not
batched (:func:`batch_key` is None): such scenes run one by one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.failures import (
    NEWTON_CONVERGED,
    NEWTON_MAX_IT,
    NEWTON_NAN,
    NEWTON_SINGULAR,
    StepResult,
    reason_name,
)
from epimech.discretisation.schemes import SCHEMES, weights
from epimech.run.loop import SimulationError, mean_angle
from epimech.run.uniform_problem import (
    MAX_NEWTON,
    SCHEME_INPUTS,
    HomogeneousProblem,
    scene_numbers,
    spd_failure,
    spd_failures,
    to_tensor,
)
from epimech.scene import Scene
from epimech.scene.loadings import Loading, make_loading

#: The uniform Newton's reasons by the outcome index of :meth:`PointBatch.newton`.
OUTCOME_REASONS = (NEWTON_CONVERGED, NEWTON_NAN, NEWTON_SINGULAR, NEWTON_MAX_IT)
NEWTON_LABEL = "Newton (uniform field)"
RUNNING, COMPLETED, FAILED = 0, 1, 2
DIAGNOSTICS = ("sigma", "Dr", "entropy_production", "c", "elongation")


def batch_key(scene: Scene) -> tuple | None:
    """Scenes with equal keys can be integrated in one batch; None: this scene is not batched
    (a 2D run, or :func:`uniform_key` is None)."""
    return uniform_key(scene) if scene.solver.kind == "homogeneous" else None


def uniform_key(scene: Scene) -> tuple | None:
    """What a scene run as a uniform field shares with the others of its batch; None: it cannot be
    batched (adaptive steps, a non-isotropic initial M, no uniform solution, a field coefficient)."""
    if scene.time.adaptive or scene.initial.M != "isotropic":
        return None
    if scene.time.scheme not in SCHEMES or make_loading(loading=scene.loading).homogeneous is None:
        return None
    try:
        structure = HomogeneousProblem.structure(scene)
    except SimulationError:
        return None
    return (structure, scene.time.scheme, scene.solver.newton_rtol)


def breakpoints_of(scene: Scene, loading: Loading) -> list[float]:
    """The breakpoints a single run's step control uses (loading's and time.breakpoints in (0, t_end))."""
    t_end = scene.time.t_end
    return sorted(b for b in [*loading.breakpoints, *scene.time.breakpoints] if 0.0 < b < t_end)


@dataclass
class PointHistory:
    """The accepted steps of one point, for its series: per step t, dt, t_eval, Newton iterations,
    cut-backs, area and the row of inputs the step was solved with (u at its end)."""

    t: list[float] = field(default_factory=list)
    dt: list[float] = field(default_factory=list)
    t_eval: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    cutbacks: list[int] = field(default_factory=list)
    area: list[float] = field(default_factory=list)
    inputs: list[np.ndarray] = field(default_factory=list)


class UniformBatch:
    """Scenes of one :func:`batch_key`, integrated together to their t_end or steady state.

    ``problems``: compiled problems by structure, shared with single runs (a sweep's cache).
    ``record``: keep every accepted step for :meth:`series` (a fit); otherwise only the last.
    ``initial``: M at t = 0 per point (3 components xx, xy, yy), default M0 I (continuation).
    """

    def __init__(
        self,
        scenes: Sequence[Scene],
        problems: dict[tuple, HomogeneousProblem] | None = None,
        *,
        record: bool = False,
        initial: np.ndarray | None = None,
    ) -> None:
        t0 = time.perf_counter()
        keys = {uniform_key(s) for s in scenes}
        if not scenes or None in keys or len(keys) != 1:
            raise SimulationError("a uniform batch needs scenes of one structure, scheme and Newton tolerance")
        self.scenes = list(scenes)
        self.n = n = len(scenes)
        self.scheme = scenes[0].time.scheme
        self.rtol = scenes[0].solver.newton_rtol
        self.loadings = [make_loading(loading=s.loading) for s in scenes]
        self.problem = self._problem(problems)
        self.batch = self.problem.exprs[0].batch(n, primary="RJ")
        self._set_coefficients()
        self._init_time(initial)
        self.record = record
        self.history = [PointHistory() for _ in range(n)] if record else []
        self.setup_time = time.perf_counter() - t0
        self.wall_time = 0.0

    def _problem(self, problems: dict[tuple, HomogeneousProblem] | None) -> HomogeneousProblem:
        s = self.scenes[0]
        key = HomogeneousProblem.structure(s)
        if problems is not None and key in problems:
            return problems[key]
        problem = HomogeneousProblem(model=s.model, signal=s.signal, loading=self.loadings[0], kind=s.loading.type)
        if problems is not None:
            problems[key] = problem
        return problem

    def _set_coefficients(self) -> None:
        """Coefficients, signal angle and time-independent loading constants, per point (as
        :meth:`HomogeneousProblem.configure`); the time-dependent constants are set each step."""
        numbers = [scene_numbers(s.model, s.signal) for s in self.scenes]
        for name in numbers[0][0]:
            vals = np.array([v[name] for v, _ in numbers])
            self.batch.set(**{f"model_{name}": np.where(np.isfinite(vals), vals, 0.0)})
        self.batch.set(phi=np.array([phi for _, phi in numbers]))
        self.timed: dict[str, list[tuple[int, Any]]] = {}
        for name in self.problem.loading_names:
            consts = [ld.constants[name] for ld in self.loadings]
            self.batch.set(**{f"loading_{name}": np.array([c.initial for c in consts])})
            timed = [(i, c.at) for i, c in enumerate(consts) if c.at is not None]
            if timed:
                self.timed[name] = timed

    def _init_time(self, initial: np.ndarray | None) -> None:
        n, scenes = self.n, self.scenes
        self.t = np.zeros(n)
        self.dt_target = np.array([s.time.dt for s in scenes])
        self.dt = self.dt_target.copy()
        self.t_end = np.array([s.time.t_end for s in scenes])
        self.max_cuts = np.array([s.time.max_cutbacks for s in scenes])
        self.steady_tol = np.array([s.time.steady_tol for s in scenes])
        bps = [breakpoints_of(s, ld) for s, ld in zip(scenes, self.loadings, strict=True)]
        width = max([len(b) for b in bps] + [1])
        self.bps = np.full((n, width), np.inf)
        for i, b in enumerate(bps):
            self.bps[i, : len(b)] = b
        self.cuts = np.zeros(n, dtype=int)
        self.total_cuts = np.zeros(n, dtype=int)
        self.dt_prev = np.full(n, np.nan)  # NaN: none (the start, after a breakpoint)
        M0 = np.array([s.model.M0 for s in scenes])
        self.m_n = np.stack([M0, 0 * M0, M0], axis=1) if initial is None else np.array(initial, dtype=float)
        self.m_nm1 = self.m_n.copy()
        self.u = np.zeros((n, self.problem.n))
        self.u[:, :3] = self.m_n
        self.area = np.array([s.geometry.length * s.geometry.height for s in scenes])
        self.steps = np.zeros(n, dtype=int)
        self.row_iterations = np.zeros(n, dtype=int)  # Newton iterations of the accepted attempts
        self.iterations = np.zeros(n, dtype=int)  # of every attempt
        self.status = np.full(n, RUNNING)
        self.steady = np.zeros(n, dtype=bool)
        self.errors: list[str | None] = [None] * n
        self.batch.set(u=self.u, M_n=self.m_n, M_nm1=self.m_n)
        self.last = np.zeros((n, 5))  # the last row: t, dt, t_eval, iterations, cut-backs
        self.initial_inputs = self.batch.inputs.copy()
        self.initial_area = self.area.copy()
        self.last_inputs = self.batch.inputs.copy()
        self.solved = np.zeros(n, dtype=bool)
        self.status[self.t >= self.t_end * (1.0 - 1e-12)] = COMPLETED

    # --- the time loop ------------------------------------------------------------------
    def run(self) -> UniformBatch:
        """Integrate every point to its end; failures are recorded per point (:attr:`errors`)."""
        t0 = time.perf_counter()
        while True:
            act = np.flatnonzero(self.status == RUNNING)
            if not act.size:
                break
            self._attempt(act)
        self.wall_time += time.perf_counter() - t0
        return self

    def _propose(self, act: np.ndarray) -> np.ndarray:
        """FixedStepControl.propose for each point: dt, clipped to t_end and the next breakpoint."""
        t = self.t[act]
        h = np.minimum(self.dt[act], self.t_end[act] - t)
        bps = self.bps[act]
        ahead = bps > (t * (1.0 + 1e-12) + 1e-14)[:, None]
        nxt = np.where(ahead, bps, np.inf).min(axis=1)
        clip = np.isfinite(nxt) & (t + h > nxt * (1.0 + 1e-12))
        return np.where(clip, nxt - t, h)

    def _weights(self, h: np.ndarray, dt_prev: np.ndarray) -> np.ndarray:
        """The scheme's (a1, a0, am, alpha) per point, from :func:`weights` for each distinct (h, dt_prev)."""
        if self.scheme != "bdf2":  # weights independent of the step sizes
            w = weights(self.scheme, 1.0, None)
            return np.tile([getattr(w, k) for k in SCHEME_INPUTS], (h.size, 1))
        pairs = np.stack([h, np.where(np.isnan(dt_prev), -1.0, dt_prev)], axis=1)
        uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
        table = np.array(
            [[getattr(weights(self.scheme, a, b if b > 0 else None), k) for k in SCHEME_INPUTS] for a, b in uniq]
        )
        return table[inverse.ravel()]

    def _attempt(self, act: np.ndarray) -> None:
        """One step attempt of every running point (as HomogeneousRun.attempt), then accept or cut back."""
        h = self._propose(act)
        w = self._weights(h, self.dt_prev[act])
        t_eval = self.t[act] + w[:, 3] * h
        u0 = self.u[act]
        u0[:, :3] = self.m_n[act]
        self.batch.set(act, M_n=self.m_n[act], M_nm1=self.m_nm1[act], dt=h, t=t_eval, u=u0)
        self.batch.set(act, **{k: w[:, j] for j, k in enumerate(SCHEME_INPUTS)})
        for name, timed in self.timed.items():
            pos = {int(i): j for j, i in enumerate(act)}
            vals = [(pos[i], at(t_eval[pos[i]])) for i, at in timed if i in pos]
            if vals:
                rows, v = zip(*vals, strict=True)
                self.batch.set(act[list(rows)], **{f"loading_{name}": np.array(v)})
        ok, its, outcome = self.batch.newton("u", act, self.rtol, MAX_NEWTON)
        self.iterations[act] += its
        why = {j: spd for j, spd in spd_failures(self.batch.get("u", act)[:, :3]).items() if ok[j]}
        for j in np.flatnonzero(~ok):
            reason = reason_name(OUTCOME_REASONS[outcome[j]])
            why[int(j)] = f"{NEWTON_LABEL} did not converge ({reason}; {its[j]} iterations)"
        good = np.ones(len(act), dtype=bool)
        good[list(why)] = False
        if why:
            self._reject(act[~good], h[~good], [why[int(j)] for j in np.flatnonzero(~good)])
        if good.any():
            self._accept(act[good], h[good], t_eval[good], its[good])

    def _reject(self, idx: np.ndarray, h: np.ndarray, why: list[str]) -> None:
        """FixedStepControl.reject of a failed solve or end-of-step check (``why``): dt/2, or the
        point fails after max_cutbacks cut-backs in a row."""
        over = self.cuts[idx] >= self.max_cuts[idx]
        for i, hi, w in zip(idx[over], h[over], np.asarray(why, dtype=object)[over], strict=True):
            self._fail(i, f"{w} at t = {self.t[i]:.6g} with dt = {hi:.3g} after {self.cuts[i]} cut-backs")
        keep = idx[~over]
        self.cuts[keep] += 1
        self.total_cuts[keep] += 1
        self.dt[keep] = h[~over] / 2.0

    def _fail(self, i: int, message: str) -> None:
        self.status[i] = FAILED
        self.errors[i] = message

    def _accept(self, idx: np.ndarray, h: np.ndarray, t_eval: np.ndarray, its: np.ndarray) -> None:
        """Accept the solved, admissible steps (HomogeneousRun.accept and the loop's bookkeeping),
        then test for the end and the steady state."""
        step_cuts = self.cuts[idx].copy()
        self.cuts[idx] = 0
        dt = self.dt[idx]
        self.dt[idx] = np.where(dt < self.dt_target[idx], np.minimum(self.dt_target[idx], 2.0 * h), dt)
        u = self.batch.get("u", idx)
        self.area[idx] *= np.exp(h * (u[:, 3] + u[:, 6]))
        self.m_nm1[idx] = self.m_n[idx]
        self.m_n[idx] = u[:, :3]
        self.u[idx] = u
        self.t[idx] += h
        self.steps[idx] += 1
        self.row_iterations[idx] += its
        t = self.t[idx]
        at_bp = (np.abs(self.bps[idx] - t[:, None]) <= 1e-12 * np.maximum(1.0, np.abs(self.bps[idx]))).any(axis=1)
        self.dt_prev[idx] = np.where(at_bp, np.nan, h)
        self.last[idx] = np.stack([t, h, t_eval, its, step_cuts], axis=1)
        self.last_inputs[idx] = self.batch.inputs[idx]
        self.solved[idx] = True
        if self.record:
            self._record(idx)
        self._finish_points(idx, h)

    def _finish_points(self, idx: np.ndarray, h: np.ndarray) -> None:
        """The loop's end tests after an accepted step: the steady state, then t_end."""
        t = self.t[idx]
        change = np.max(np.abs(self.m_n[idx] - self.m_nm1[idx]), axis=1) / (h * np.max(np.abs(self.m_n[idx]), axis=1))
        tol = self.steady_tol[idx]
        passed = (self.bps[idx] <= t[:, None]) | np.isinf(self.bps[idx])  # every breakpoint behind
        steady = (tol > 0) & passed.all(axis=1) & (change < tol)
        self.steady[idx[steady]] = True
        done = steady | (t >= self.t_end[idx] * (1.0 - 1e-12))
        self.status[idx[done]] = COMPLETED

    def _record(self, idx: np.ndarray) -> None:
        for i in idx:
            hist = self.history[i]
            t, dt, t_eval, its, cuts = self.last[i]
            hist.t.append(float(t))
            hist.dt.append(float(dt))
            hist.t_eval.append(float(t_eval))
            hist.iterations.append(int(its))
            hist.cutbacks.append(int(cuts))
            hist.area.append(float(self.area[i]))
            hist.inputs.append(self.last_inputs[i].copy())

    # --- results ------------------------------------------------------------------------
    def diagnostics(self, inputs: np.ndarray) -> dict[str, np.ndarray]:
        """sigma, D_r, entropy production, c and c Theta for rows of inputs (as :attr:`PointBatch.inputs`)."""
        expr = self.problem.exprs[1]
        diag = expr.batch(inputs.shape[0])
        for name, col in self.batch.columns.items():
            diag.inputs[:, diag.columns[name]] = inputs[:, col]
        return {k: diag.evaluate(k) for k in DIAGNOSTICS}

    def final_rows(self) -> list[dict[str, Any]]:
        """Each point's last series row (as series.h5's last line), with its status, error and counts."""
        d = self.diagnostics(self.last_inputs)
        ucol = self.batch.columns["u"]
        u = self.last_inputs[:, ucol]
        rows = []
        for i in range(self.n):
            solved = bool(self.solved[i])
            nan22 = np.full((2, 2), np.nan)
            rows.append(
                {
                    "status": "failed" if self.status[i] == FAILED else "completed",
                    "error": self.errors[i],
                    "t": float(self.last[i, 0]),
                    "steps": int(self.steps[i]),
                    "newton_iterations": int(self.row_iterations[i]),
                    "c": float(d["c"][i]),
                    "theta": mean_angle(d["elongation"][i]),
                    "M": to_tensor(u[i, :3]),
                    "grad_v": u[i, 3:7].reshape(2, 2) if solved else nan22,
                    "sigma": d["sigma"][i] if solved else nan22,
                }
            )
        return rows

    def state(self) -> dict[str, np.ndarray]:
        """The final M (3 components) and unknowns u per point (continuation starts from them)."""
        return {"M": self.m_n.copy(), "u": self.u.copy()}


def series_rows(batch: UniformBatch, i: int) -> list[dict[str, Any]]:
    """Point i's series (``record=True``) as series.h5 rows (:func:`epimech.run.loop.state_row`),
    from t = 0; the diagnostics of all its steps are evaluated in one call."""
    return history_rows(batch, batch.initial_inputs[i], batch.initial_area[i], batch.history[i])


def history_rows(batch: UniformBatch, initial: np.ndarray, area0: float, hist: PointHistory) -> list[dict[str, Any]]:
    """series.h5 rows from the inputs at t = 0 and the recorded steps of one point."""
    from epimech.discretisation.diagnostics import ShapeCheck
    from epimech.run.loop import state_row

    rows_in = np.vstack([initial[None], *(r[None] for r in hist.inputs)])
    d = batch.diagnostics(rows_in)
    u = rows_in[:, batch.batch.columns["u"]]
    m = u[:, :3]
    finite = np.isfinite(m).all(axis=1)
    M = np.stack([m[:, 0], m[:, 1], m[:, 1], m[:, 2]], axis=1).reshape(-1, 2, 2)
    lam = np.full(len(m), -np.inf)
    lam[finite] = np.linalg.eigvalsh(M[finite]).min(axis=1)
    det = m[:, 0] * m[:, 2] - m[:, 1] ** 2
    meta = [(0.0, 0.0, 0.0, 0, 0, area0)]
    meta += list(zip(hist.t, hist.dt, hist.t_eval, hist.iterations, hist.cutbacks, hist.area, strict=True))
    rows = []
    for k, (t, dt, t_eval, its, cuts, area) in enumerate(meta):
        step = None
        if k:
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


class OnePoint:
    """The step of one uniform scene on a one-row :class:`UniformBatch`, for
    :func:`epimech.run.step_control.take_step` (the single run's own controller): the inputs are
    written into the row and one call of the C Newton solves it. No diagnostics per step: the
    accepted steps are recorded and their series rows evaluated in blocks (:meth:`take_rows`)."""

    newton_label = NEWTON_LABEL

    def __init__(self, scene: Scene, problems: dict[tuple, HomogeneousProblem]) -> None:
        self.one = UniformBatch([scene], problems)
        self.scheme = self.one.scheme
        b = self.one.batch
        self.row = b.inputs[0]
        self.cols = {k: b.columns[k] for k in ("u", "M_n", "M_nm1", "dt", "t", *SCHEME_INPUTS)}
        self.timed = [(b.columns[f"loading_{k}"], at) for k, [(_, at)] in self.one.timed.items()]
        self.rows = np.zeros(1, dtype=np.intc)
        self.m_n = self.one.m_n[0].copy()
        self.m_nm1 = self.m_n.copy()
        self.u = self.one.u[0].copy()
        self.area = float(self.one.area[0])
        self.history = PointHistory()
        self._rows_taken = False
        self._weights: dict[tuple[float, float | None], tuple[float, np.ndarray, np.ndarray]] = {}

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult:
        prepared = self._weights.get((h, dt_prev))
        if prepared is None:  # the step's scheme inputs as one (columns, values) assignment
            w = weights(self.scheme, h, dt_prev)
            idx = np.array([self.cols[k].start for k in ("dt", *SCHEME_INPUTS)])
            values = np.array([h, *(getattr(w, k) for k in SCHEME_INPUTS)])
            prepared = self._weights[(h, dt_prev)] = (w.alpha, idx, values)
        alpha, scheme_cols, values = prepared
        t_eval = t + alpha * h
        row, cols = self.row, self.cols
        row[cols["u"]] = self.u
        row[cols["u"].start : cols["u"].start + 3] = self.m_n
        row[cols["M_n"]] = self.m_n
        row[cols["M_nm1"]] = self.m_nm1
        row[scheme_cols] = values
        row[cols["t"]] = t_eval
        for col, at in self.timed:
            row[col] = at(t_eval)
        ok, its, outcome = self.one.batch.newton("u", self.rows, self.one.rtol, MAX_NEWTON)
        reason = int(OUTCOME_REASONS[outcome[0]])
        return StepResult(bool(ok[0]), int(its[0]), reason, detail="" if ok[0] else reason_name(reason))

    def rollback(self) -> None:
        """Nothing to undo: every attempt starts from the accepted state."""

    def step_state(self) -> list[np.ndarray]:
        u = self.cols["u"].start
        return [self.row[u : u + 3]]

    def check_step(self) -> str | None:
        """The single run's end-of-step check (a failure is a cut-back in take_step)."""
        return spd_failure(self.step_state()[0])

    def accept(self, t: float, h: float, t_eval: float, its: int, cuts: int) -> float:
        """Take the solved step (t: its start); returns the step change max|dM| / (h max|M|)."""
        u = self.row[self.cols["u"]].copy()
        self.area *= math.exp(h * (u[3] + u[6]))
        self.m_nm1, self.m_n, self.u = self.m_n, u[:3].copy(), u
        hist = self.history
        hist.t.append(t + h)
        hist.dt.append(h)
        hist.t_eval.append(t_eval)
        hist.iterations.append(its)
        hist.cutbacks.append(cuts)
        hist.area.append(self.area)
        hist.inputs.append(self.row.copy())
        new, old = self.m_n.tolist(), self.m_nm1.tolist()
        return max(abs(a - b) for a, b in zip(new, old, strict=True)) / (h * max(map(abs, new)))

    def take_rows(self) -> list[dict[str, Any]]:
        """The series rows of the steps accepted since the last call (the first call: and t = 0's)."""
        rows = history_rows(self.one, self.one.initial_inputs[0], float(self.one.initial_area[0]), self.history)
        first, self._rows_taken = not self._rows_taken, True
        self.history = PointHistory()
        return rows if first else rows[1:]
