"""Uniform scenes integrated together as one vectorised implicit system: the one uniform stepper.

Every uniform-field run is a batch: a single ``epimech run`` with ``solver.kind = "uniform"`` is a
batch of one point (:class:`epimech.run.uniform.run.UniformRun`), a sweep's or a fit's points of one
structure are a batch of many. The scenes of a batch share what the compiled uniform problem depends
on (:meth:`epimech.discretisation.uniform_step.UniformProblem.structure`: loading type, energy, active
coefficients), the time scheme, fixed or adaptive steps and the Newton tolerance; everything else
(coefficient values, signal angle, loading constants, dt, t_end, breakpoints, steady_tol,
max_cutbacks, adaptive tolerances) is per point. One call of the C Newton
(:meth:`epimech.discretisation.pointwise.PointBatch.newton`) solves the step of every point that
attempts one, with the compiled UFL residual and Jacobian of the uniform problem.

Each round, every running point makes one attempt through :func:`epimech.run.stepping.stepper.
attempt_round`, the step logic of every run: so each point takes exactly the steps, cut-backs,
rejections, breakpoint restarts and steady stop of its single run. A point that fails is recorded
with the error its single run raises; the others go on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.forms.schemes import WEIGHT_NAMES, scheme
from epimech.discretisation.solvers.failures import (
    NEWTON_CONVERGED,
    NEWTON_MAX_IT,
    NEWTON_NAN,
    NEWTON_SINGULAR,
    reason_name,
)
from epimech.discretisation.uniform_step import (
    MAX_NEWTON,
    SCHEME_INPUTS,
    UniformProblem,
    UniformStepError,
    scene_numbers,
    spd_failures,
)
from epimech.run.stepping.adaptive import make_control
from epimech.run.stepping.control import run_breakpoints
from epimech.run.stepping.loop import SimulationError
from epimech.run.stepping.stepper import ALPHA, Attempt, Round, attempt_round
from epimech.scene import Scene
from epimech.scene.loadings import make_loading

from mpi4py import MPI

#: The uniform Newton's reasons by the outcome index of :meth:`PointBatch.newton`.
OUTCOME_REASONS = (NEWTON_CONVERGED, NEWTON_NAN, NEWTON_SINGULAR, NEWTON_MAX_IT)
RUNNING, COMPLETED, FAILED = 0, 1, 2
_SCHEME_COLUMNS = [WEIGHT_NAMES.index(k) for k in SCHEME_INPUTS]
#: The inputs of one step, as :meth:`UniformBatch.attempt` sets them.
STEP_INPUTS = ("u", "M_n", "M_nm1", "dt", "t", *SCHEME_INPUTS)


def uniform_key(scene: Scene) -> tuple | None:
    """What a scene run as a uniform field shares with the other points of its batch; None: it has
    no uniform run (a non-isotropic initial M, a loading without a uniform solution, a field
    coefficient)."""
    if scene.initial.M != "isotropic" or make_loading(loading=scene.loading).uniform is None:
        return None
    try:
        structure = UniformProblem.structure(scene)
    except UniformStepError:
        return None
    return (structure, scene.time.scheme, scene.time.adaptive, scene.solver.newton_rtol)


def batch_key(scene: Scene) -> tuple | None:
    """:func:`uniform_key` of a scene that runs as a uniform field (``solver.kind = "uniform"``), else None."""
    return uniform_key(scene) if scene.solver.kind == "uniform" else None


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


class Reasons(Sequence[str]):
    """The reason names of Newton outcomes per point, made only for the points that failed."""

    def __init__(self, outcome: np.ndarray) -> None:
        self.outcome = outcome

    def __getitem__(self, j: Any) -> Any:
        return reason_name(OUTCOME_REASONS[self.outcome[j]])

    def __len__(self) -> int:
        return len(self.outcome)


class UniformBatch:
    """Uniform scenes of one :func:`uniform_key`, integrated together to their t_end or steady state.

    ``problems``: compiled problems by structure, shared between batches (a sweep's or a fit's cache).
    ``record``: keep every accepted step for the series (:meth:`take_history`); otherwise the last.
    ``initial``: M at t = 0 per point (3 components xx, xy, yy), default M0 I (continuation).
    """

    newton_label = "Newton (uniform field)"

    def __init__(
        self,
        scenes: Sequence[Scene],
        problems: dict[tuple, UniformProblem] | None = None,
        *,
        record: bool = False,
        initial: np.ndarray | None = None,
    ) -> None:
        keys = {uniform_key(s) for s in scenes}
        if not scenes or None in keys or len(keys) != 1:
            raise SimulationError("a uniform batch needs scenes of one structure, scheme, step control and tolerance")
        self.scenes = list(scenes)
        self.n = n = len(scenes)
        self.scheme = scheme(scenes[0].time.scheme)
        self.rtol = scenes[0].solver.newton_rtol
        self.loadings = [make_loading(loading=s.loading) for s in scenes]
        self.problem = self._problem(problems)
        self.batch = self.problem.exprs[0].batch(n, primary="RJ")
        cols = self.batch.columns  # the inputs each attempt sets, in the order attempt() stacks them
        self._step_columns = np.concatenate([np.arange(cols[k].start, cols[k].stop) for k in STEP_INPUTS])
        self._set_coefficients()
        bps = [run_breakpoints(ld.breakpoints, s.time) for s, ld in zip(scenes, self.loadings, strict=True)]
        self.control = make_control(self.scheme, [s.time for s in scenes], bps, MPI.COMM_SELF)
        self.checkpoint_every = np.array([s.output.checkpoint_interval for s in scenes])
        self.record = record
        self._init_state(initial)

    def _problem(self, problems: dict[tuple, UniformProblem] | None) -> UniformProblem:
        s = self.scenes[0]
        key = UniformProblem.structure(s)
        if problems is not None and key in problems:
            return problems[key]
        problem = UniformProblem(model=s.model, signal=s.signal, loading=self.loadings[0], kind=s.loading.type)
        if problems is not None:
            problems[key] = problem
        return problem

    def _set_coefficients(self) -> None:
        """Coefficients, signal angle and time-independent loading constants, per point; the
        time-dependent constants are set at each attempt."""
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

    def _init_state(self, initial: np.ndarray | None) -> None:
        n, scenes = self.n, self.scenes
        self.t = np.zeros(n)
        self.dt_prev = np.full(n, np.nan)  # NaN: no history (the start, after a breakpoint)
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
        self.history = [PointHistory() for _ in range(n)] if self.record else []
        everyone = np.arange(n)
        self.status[self.control.done(everyone, self.t)] = COMPLETED
        self.control.start(everyone, self.t, lambda: self.state(everyone))

    # --- the System of the stepper ------------------------------------------------------
    def attempt(self, idx: np.ndarray, t: np.ndarray, h: np.ndarray, dt_prev: np.ndarray, w: np.ndarray) -> Attempt:
        """Solve the step of the points ``idx`` from their accepted state (inputs set here)."""
        t_eval = t + w[:, ALPHA] * h
        m_n = self.m_n[idx]
        u0 = self.u[idx]
        u0[:, :3] = m_n
        step = [u0, m_n, self.m_nm1[idx], h[:, None], t_eval[:, None], w[:, _SCHEME_COLUMNS]]
        self.batch.inputs[idx[:, None], self._step_columns] = np.concatenate(step, axis=1)
        if self.timed:
            pos = {int(i): j for j, i in enumerate(idx)}
            for name, timed in self.timed.items():
                vals = [(pos[i], at(t_eval[pos[i]])) for i, at in timed if i in pos]
                if vals:
                    rows, v = zip(*vals, strict=True)
                    self.batch.set(idx[list(rows)], **{f"loading_{name}": np.array(v)})
        ok, its, outcome = self.batch.newton("u", idx, self.rtol, MAX_NEWTON)
        self.iterations[idx] += its
        return Attempt(ok, its, Reasons(outcome))

    def check_step(self, idx: np.ndarray) -> dict[int, str]:
        """M of the solved step finite and positive-definite."""
        return spd_failures(self.batch.get("u", idx)[:, :3])

    def rollback(self, idx: np.ndarray) -> None:
        """Nothing to undo: every attempt starts from the accepted state."""

    def state(self, idx: np.ndarray) -> list[np.ndarray]:
        return [self.m_n[idx]]

    def step_state(self, idx: np.ndarray) -> list[np.ndarray]:
        return [self.batch.get("u", idx)[:, :3]]

    def take_solved(self, idx: np.ndarray, h: np.ndarray) -> None:
        """Advance the points' state to their solved step of size h (M, u, the area: d ln A/dt = tr L)."""
        u = self.batch.get("u", idx)
        self.area[idx] *= np.exp(h * (u[:, 3] + u[:, 6]))
        self.m_nm1[idx] = self.m_n[idx]
        self.m_n[idx] = u[:, :3]
        self.u[idx] = u

    # --- the time loop ------------------------------------------------------------------
    def run(self, until_step: int | None = None) -> UniformBatch:
        """Integrate every point to its end (or until it has taken ``until_step`` steps); failures
        are recorded per point (:attr:`errors`)."""
        while True:
            running = self.status == RUNNING
            if until_step is not None:
                running &= self.steps < until_step
            act = np.flatnonzero(running)
            if not act.size:
                return self
            r = attempt_round(self, self.control, act, self.t[act], self.dt_prev[act])
            for j, message in r.failed.items():
                self.status[act[j]] = FAILED
                self.errors[act[j]] = message
            if (a := np.flatnonzero(r.accepted)).size:
                self._accept(r, a)

    def _accept(self, r: Round, a: np.ndarray) -> None:
        """Take the accepted steps (positions ``a`` of the round), then test for a steady state and
        the end; the step history restarts at every output.checkpoint_interval steps, as in a single
        run (whose results do not depend on when its checkpoints are written)."""
        idx, h = r.idx[a], r.h[a]
        self.take_solved(idx, h)
        self.t[idx] = t = r.t_new[a]
        self.dt_prev[idx] = r.dt_prev_new[a]
        self.steps[idx] += 1
        self.row_iterations[idx] += r.iterations[a]
        last = self.last
        last[idx, 0], last[idx, 1], last[idx, 2], last[idx, 3], last[idx, 4] = (
            t,
            h,
            r.t_eval[a],
            r.iterations[a],
            r.cutbacks[a],
        )
        self.last_inputs[idx] = self.batch.inputs[idx]
        self.solved[idx] = True
        if self.record:
            for i in idx:
                self._record(int(i))
        done = self.control.done(idx, t)
        if self.control.steady_tests:
            dm = np.max(np.abs(self.m_n[idx] - self.m_nm1[idx]), axis=1)
            steady = self.control.steady(idx, t, dm / (h * np.max(np.abs(self.m_n[idx]), axis=1)))
            self.steady[idx[steady]] = True
            done |= steady
        self.status[idx[done]] = COMPLETED
        if self.control.judges:  # a history that restarts at every checkpoint interval
            every = self.checkpoint_every[idx]
            due = idx[(every > 0) & (self.steps[idx] % np.maximum(every, 1) == 0)]
            if due.size:
                self.control.start(due, self.t[due], lambda: self.state(due))

    def _record(self, i: int) -> None:
        hist = self.history[i]
        t, dt, t_eval, its, cuts = self.last[i]
        hist.t.append(float(t))
        hist.dt.append(float(dt))
        hist.t_eval.append(float(t_eval))
        hist.iterations.append(int(its))
        hist.cutbacks.append(int(cuts))
        hist.area.append(float(self.area[i]))
        hist.inputs.append(self.last_inputs[i].copy())

    def take_history(self, i: int) -> PointHistory:
        """Point i's steps recorded since the last call (``record``)."""
        hist, self.history[i] = self.history[i], PointHistory()
        return hist

    def restore(self, i: int, *, t: float, steps: int, dt_prev: float | None, arrays: dict[str, np.ndarray]) -> None:
        """Point i continues from a checkpoint: the loop's t, steps and history, and its arrays."""
        self.t[i], self.steps[i] = t, steps
        self.dt_prev[i] = np.nan if dt_prev is None else dt_prev
        self.restore_arrays(i, arrays)
        self.status[i] = COMPLETED if self.control.done(np.array([i]), self.t[i : i + 1])[0] else RUNNING

    def restore_arrays(self, i: int, arrays: dict[str, np.ndarray]) -> None:
        """Point i's M_n, M_nm1, u and area from :meth:`checkpoint_arrays`."""
        self.m_n[i], self.m_nm1[i], self.u[i] = arrays["m_n"], arrays["m_nm1"], arrays["u"]
        self.area[i] = float(arrays["area"])

    def checkpoint_arrays(self, i: int) -> dict[str, np.ndarray]:
        """Point i's state that a restart continues from."""
        return {"m_n": self.m_n[i], "m_nm1": self.m_nm1[i], "u": self.u[i], "area": np.array(self.area[i])}
