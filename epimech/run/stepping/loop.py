"""The time loop every solver of a scene shares: step control, checks, outputs, logging, restart.

:class:`SceneRun` holds the loop; a solver subclasses it with its state and one step: the 2D
finite-element run :class:`epimech.run.fem.simulation.Simulation` and the uniform-field run
:class:`epimech.run.uniform.run.UniformRun`. Each step is tried and judged by
:func:`epimech.run.stepping.control.take_step`: a step whose Newton solve fails is retried with dt/2 up
to ``time.max_cutbacks`` times; with ``time.adaptive`` an error estimate also rejects steps and sets
the next dt (:mod:`epimech.run.stepping.adaptive`), otherwise dt grows back by 2x per step after a cut-back.
Loading breakpoints (the end of a stretch) are hit exactly, and multistep schemes restart there.
The solver checks the end state of every solved step before it is accepted
(:meth:`SceneRun.check_step`: M SPD, no inverted cell); a failure is a cut-back like a failed
solve. A step that cannot be made stops the run with a :class:`SimulationError` that names the
cause, the time and the place, after the outputs written so far are closed.

The run's log (INFO and above, on rank 0) goes to ``run.log`` in its directory through a handler
that is attached to the ``epimech`` package logger for the duration of the run only
(:func:`run_log`); where else the records go is for the application to configure (the CLI shows
them on rank 0's stderr).
"""

from __future__ import annotations

import contextlib
import json
import logging
import platform
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from epimech import (
    __version__,
    _dolfinx,  # noqa: F401
)
from epimech.discretisation.boundaries import MeshLoading
from epimech.discretisation.forms.schemes import Scheme
from epimech.errors import EpimechError
from epimech.run.collective import on_root
from epimech.run.output.checkpoint import (
    CheckpointError,
    LoopState,
    RunInterrupted,
    StopRequest,
    read_arrays,
    stop_on_signals,
    write_arrays,
)
from epimech.run.output.faults import OutputFault, OutputGuard, check_room, describe
from epimech.run.output.lock import OutputLock
from epimech.run.output.writers import SeriesWriter, state_row, write_json  # noqa: F401  (state_row: the contract)
from epimech.run.stepping.adaptive import make_control
from epimech.run.stepping.control import StepControl, StepFailure
from epimech.run.stepping.stepper import ONE, ScalarSystem, Step, take_step
from epimech.scene.schema import Scene

import dolfinx
from mpi4py import MPI

if TYPE_CHECKING:
    from epimech.discretisation.problem import StepResult

log = logging.getLogger(__name__)


def read_run_json(out: Path) -> dict[str, Any]:
    """The run.json of run directory ``out`` (a restart continues its record)."""
    try:
        info = json.loads((out / "run.json").read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"'{out / 'run.json'}' cannot be read: {e}") from None
    if not isinstance(info, dict):
        raise CheckpointError(f"'{out / 'run.json'}' is not a run record (a JSON object)")
    return info


#: The logger whose records a run writes to its run.log (the package's: every module logs below it).
PACKAGE_LOGGER = "epimech"
RUN_LOG_FORMAT = "%(asctime)s %(levelname)s %(message)s"

#: series.h5 is written at most this often (seconds; rows in between are buffered)
SERIES_FLUSH_INTERVAL = 1.0

Observer = Callable[[Any, float, int], None]


class SimulationError(EpimechError, RuntimeError):
    """A run that cannot continue; the message names the cause, the time and the place."""


@dataclass
class RunSummary:
    out: Path
    steps: int
    t: float
    newton_iterations: int
    cutbacks: int
    wall_time: float
    info: dict[str, Any] = field(default_factory=dict)


@contextmanager
def run_log(path: Path, comm: MPI.Comm, *, append: bool = False, quiet: bool = False) -> Iterator[None]:
    """For the duration: the ``epimech`` loggers' INFO records into ``path`` (rank 0; appended to on a
    restart). ``quiet``: they go there only, not on to the handlers the application configured.
    The logger's level, propagation and handlers are as before afterwards."""
    pkg = logging.getLogger(PACKAGE_LOGGER)
    level, propagate = pkg.level, pkg.propagate
    handler: logging.Handler | None = None
    if comm.rank == 0:
        handler = logging.FileHandler(path, mode="a" if append else "w")
        handler.setLevel(logging.INFO)
        handler.setFormatter(logging.Formatter(RUN_LOG_FORMAT))
        pkg.addHandler(handler)
    if pkg.getEffectiveLevel() > logging.INFO:
        pkg.setLevel(logging.INFO)
    if quiet:
        pkg.propagate = False
    try:
        yield
    finally:
        pkg.setLevel(level)
        pkg.propagate = propagate
        if handler is not None:
            pkg.removeHandler(handler)
            handler.close()


def _progress_bar(enabled: bool, total: float) -> Any:
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="t",
        file=sys.stderr,
        dynamic_ncols=True,
        mininterval=0.5 if sys.stderr.isatty() else 10.0,
        bar_format="{l_bar}{bar}| t={n:.3g}/{total:.3g} [{elapsed}<{remaining}{postfix}]",
    )


@dataclass
class LoopRun:
    """What one call of :meth:`SceneRun.run` works with: its outputs, step control and counters."""

    out: Path
    info: dict[str, Any]
    control: StepControl
    series: SeriesWriter | None
    fields: Any
    bar: Any
    stop: StopRequest
    guard: OutputGuard
    t: float = 0.0
    step: int = 0
    newton_iterations: int = 0
    dt_prev: float | None = None
    step_times: list[float] = field(default_factory=list)
    wall0: float = field(default_factory=time.perf_counter)
    last_checkpoint_wall: float = field(default_factory=time.perf_counter)
    status: str = "completed"
    error: str | None = None
    steady: bool = False

    def state(self) -> LoopState:
        """The loop's state for a checkpoint."""
        return LoopState(
            self.t,
            self.step,
            self.dt_prev,
            self.newton_iterations,
            self.control.state(0),
            self.fields.count if self.fields is not None else 0,
            self.step + 1 if self.series else 0,
        )


class SceneRun:
    """The time loop shared by every solver of a scene (2D finite elements, uniform field).

    A subclass provides the state and one step: ``set_initial``, ``attempt(t, h, dt_prev)`` (one
    implicit step, returns a :class:`StepResult`), ``rollback``, ``accept``, ``row`` (one line of
    series.h5), ``check``, ``step_change`` (max |M(t+h) - M(t)| / (h |M|) of the last step),
    ``open_fields``/``write_fields`` and ``info``. :meth:`run` does step control, breakpoints,
    outputs and logging the same way for all of them. A run is a context manager: leaving
    ``with`` calls :meth:`close` (the collective teardown of the solver, on every rank).
    """

    scene: Scene
    comm: MPI.Comm
    loading: MeshLoading
    scheme: Scheme
    setup_time: float = 0.0
    series_buffered = False  # uniform runs keep rows in memory and write series.h5 once
    newton_label = "Newton (SNES)"  # how failures name the nonlinear solver
    closed = False  # set by close(): the run cannot be used any more

    # --- to be provided by a solver ---------------------------------------------------
    def load_inputs(self) -> None:
        """Read input files the run needs (before the output directory is touched: a bad file loses nothing)."""

    def set_initial(self) -> None:
        raise NotImplementedError

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult:
        raise NotImplementedError

    def rollback(self) -> None:
        raise NotImplementedError

    def accept(self) -> None:
        raise NotImplementedError

    def row(self, t: float, dt: float, t_eval: float, its: int, cutbacks: int, solved: bool) -> dict[str, Any]:
        """One series.h5 row; ``t_eval``: where the step's rates and stresses were evaluated."""
        raise NotImplementedError

    def check_step(self) -> str | None:
        """Why the end state of the step just solved (not yet accepted) is inadmissible, or None:
        :func:`epimech.run.stepping.control.take_step` then retries with a smaller dt."""
        return None

    def step_change(self) -> float:
        raise NotImplementedError

    def state(self) -> list[np.ndarray]:
        """The time-integrated state at t_n, as arrays of nodal values (for the adaptive control)."""
        raise NotImplementedError

    def step_state(self) -> list[np.ndarray]:
        """The same for the step just attempted (at t_n + dt)."""
        raise NotImplementedError

    def open_fields(self, out: Path, start: int = 0) -> Any:
        """The field writer (None: no fields); ``start``: outputs already written (restart)."""
        return None

    def write_fields(self, writer: Any, t: float) -> None:
        pass

    def info(self) -> dict[str, Any]:
        raise NotImplementedError

    def solver_metrics(self) -> dict[str, Any]:
        """run.json's ``solver_metrics`` (collective; empty: none) and their log line."""
        return {}

    def describe(self) -> str:
        return ""

    def log_warnings(self) -> None:
        """Warnings about the scene, logged at the start of a run."""

    #: The names of :meth:`checkpoint_arrays` (empty: the solver writes its own checkpoint, or none).
    checkpoint_names: tuple[str, ...] = ()

    def checkpoint_arrays(self) -> dict[str, np.ndarray]:
        """The state of a solver whose state is a few arrays alike on every rank (the uniform run), by
        :attr:`checkpoint_names`: what :meth:`save_state` writes by default."""
        raise NotImplementedError

    def restore_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Continue from :meth:`checkpoint_arrays` (after :meth:`set_initial`)."""
        raise NotImplementedError

    @property
    def restartable(self) -> bool:
        """Whether :meth:`save_state` writes checkpoints that :meth:`load_state` can resume from."""
        return bool(self.checkpoint_names)

    def save_state(self, out: Path, state: LoopState) -> None:
        """Write a checkpoint of the run's state and ``state`` (see :mod:`epimech.run.output.checkpoint`)."""
        if not self.checkpoint_names:
            return
        write_arrays(
            out,
            self.comm,
            self.checkpoint_arrays(),
            state,
            solver=self.scene.solver.kind,
            scene=self.scene.to_dict(),
            scene_file=self.scene.path,
        )
        log.info("checkpoint at t = %.6g (step %d)", state.t, state.step)

    def fresh_start(self) -> None:
        """Drop what a restart could not restore (e.g. a kept Jacobian)."""

    def load_state(self, out: Path) -> LoopState:
        """Load the checkpoint in ``out``; the loop state to continue from."""
        if not self.checkpoint_names:
            raise CheckpointError(f"solver.kind = {self.scene.solver.kind!r} runs cannot be restarted")
        arrays, st = read_arrays(out, self.comm, self.checkpoint_names, solver=self.scene.solver.kind)
        self.set_initial()
        self.restore_arrays(arrays)
        return st

    def close(self) -> None:
        """Release the solver's resources (collective: call on every rank; idempotent)."""
        self.closed = True

    def __enter__(self) -> SceneRun:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --- the time loop ----------------------------------------------------------------
    def run(
        self,
        out: Path,
        force: bool = False,
        progress: bool = True,
        quiet: bool = False,
        observers: Sequence[Observer] = (),
        restart: bool = False,
    ) -> RunSummary:
        """Integrate to time.t_end (or a steady state) writing into ``out``; ``quiet``: log to run.log
        only; each observer is called as ``observer(run, t, step)`` at t = 0 and after every accepted step.
        ``restart``: continue the run in ``out`` from its checkpoint (series.h5 drops the rows written
        after it, fields.xdmf the outputs) as if it had never stopped. SIGTERM/SIGINT end a run after
        the current step with a checkpoint (:class:`RunInterrupted`)."""
        if self.closed:
            raise SimulationError("this run was closed: create a new one to run again")
        with self._locked(out, force, restart), run_log(out / "run.log", self.comm, append=restart, quiet=quiet):
            info, st = self._resume(out) if restart else self._start()
            loop = self._open(out, info, st, restart, progress)
            try:
                self._integrate(loop, observers, first_outputs=not restart)
                self._close_outputs(loop)
            except RunInterrupted as e:
                loop.status, loop.error = "interrupted", str(e)
                raise
            except (EpimechError, KeyboardInterrupt) as e:
                loop.status, loop.error = "failed", str(e) or type(e).__name__
                raise
            finally:
                self._finish(loop)
        cutbacks = int(loop.control.total_cutbacks[0])
        return RunSummary(out, loop.step, loop.t, loop.newton_iterations, cutbacks, info["wall_time"], info)

    def _locked(self, out: Path, force: bool, restart: bool) -> OutputLock:
        """The run directory, locked for this run (:mod:`epimech.run.output.lock`): a fresh one (an
        earlier run's emptied with ``force``) or, on a restart, the run's own."""
        if restart:
            if not (out / "run.json").is_file():
                raise CheckpointError(f"'{out}' is not a run directory (no run.json)")
            return OutputLock(out, self.comm).take()
        self.load_inputs()  # before the directory is touched: a bad input file loses nothing
        return OutputLock(out, self.comm).create(force)

    def _start(self) -> tuple[dict[str, Any], LoopState]:
        """A fresh run: the initial state; the run's info and the loop state at t = 0."""
        self.set_initial()
        return self.info(), LoopState()

    def _resume(self, out: Path) -> tuple[dict[str, Any], LoopState]:
        """Load the checkpoint of ``out``; the run's info with this restart recorded."""
        comm = self.comm
        st = self.load_state(out)
        info = on_root(comm, lambda: read_run_json(out))
        restarts = info.get("restarts", [])
        restarts.append(
            {
                "t": st.t,
                "step": st.step,
                "previous_status": info.get("status"),
                "previous_t_final": info.get("t_final"),
                "ranks": comm.size,
                "overrides": self.scene.overrides,
                "command": " ".join(sys.argv),
            }
        )
        info.update(
            {
                "restarts": restarts,
                "ranks": comm.size,
                "scene": self.scene.to_dict(),
                "wall_time_before_restart": info.get("wall_time") or 0.0,
            }
        )
        log.info(
            "restart %d from the checkpoint at t = %.6g (step %d); the previous run was '%s' at t = %s",
            len(restarts),
            st.t,
            st.step,
            info.get("status"),
            info.get("t_final"),
        )
        return info, st

    def _open(self, out: Path, info: dict[str, Any], st: LoopState, restart: bool, progress: bool) -> LoopRun:
        """Log the header, open run.json, series.h5, the fields and the step control at ``st``."""
        comm, tcfg = self.comm, self.scene.time
        log.info(
            "epimech %s, DOLFINx %s, %d rank(s), %s, scheme %s, dt %g, t_end %g",
            __version__,
            dolfinx.__version__,
            comm.size,
            self.describe(),
            self.scheme.name,
            tcfg.dt,
            tcfg.t_end,
        )
        log.info("active coefficients: %s", ", ".join(info["active_coefficients"]))
        self.log_warnings()
        guard = OutputGuard(out, comm, self.restartable)
        if restart:
            guard.last_checkpoint = (st.t, st.step)
        guard.write("run.json", write_json, out / "run.json", {**info, "status": "running"}, comm)
        guard.check(st.t, st.step)
        series = (
            SeriesWriter(
                out / "series.h5",
                comm,
                {"scene": self.scene.name},
                buffered=self.series_buffered,
                flush_interval=SERIES_FLUSH_INTERVAL,
            )
            if self.scene.output.series
            else None
        )
        if series and restart:
            series.resume(st.series_rows)
        opened: list[Any] = []  # the field writer (its files: fields/, view.py), if it can be made
        guard.write("fields.xdmf", lambda: opened.append(self.open_fields(out, st.fields_written)))
        try:
            guard.check(st.t, st.step)
        except OutputFault as e:  # run.json said 'running': say why not, if it can still be written
            with contextlib.suppress(OSError):
                write_json(out / "run.json", {**info, "status": "failed", "error": str(e)}, comm)
            raise
        fields = opened[0]
        control = self.make_control()
        if restart:
            control.restore(st.control)
        self._start_control(control, st.t)
        bar = _progress_bar(progress and comm.rank == 0, tcfg.t_end)
        if bar and st.t:
            bar.update(st.t)
        return LoopRun(
            out,
            info,
            control,
            series,
            fields,
            bar,
            stop_on_signals(),
            guard,
            t=st.t,
            step=st.step,
            newton_iterations=st.newton_iterations,
            dt_prev=st.dt_prev,
        )

    def _integrate(self, loop: LoopRun, observers: Sequence[Observer], first_outputs: bool) -> None:
        """The step loop, from the outputs at its start to the last fields and the final checkpoint."""
        guard = loop.guard
        if first_outputs:
            if loop.series:
                guard.write("series.h5", loop.series.append, self.row(0.0, 0.0, 0.0, 0, 0, solved=False))
            guard.write("fields.xdmf", self._write_fields, loop.fields, 0.0)
            guard.check(loop.t, loop.step)
        for obs in observers:
            obs(self, loop.t, loop.step)
        while not self._done(loop):
            stp = self._advance(loop)
            for obs in observers:
                obs(self, loop.t, loop.step)
            guard.check(loop.t, loop.step)
            self._checkpoint_if_due(loop)
            if loop.bar:
                postfix = f"step {loop.step}, dt {stp.h:.3g}, Newton its {stp.iterations}"
                loop.bar.set_postfix_str(postfix, refresh=False)
                loop.bar.update(stp.h)
            if self._steady(loop):
                break
            self._stop_if_requested(loop)
        if loop.fields is not None and (loop.fields.last_time is None or loop.fields.last_time < loop.t):
            guard.write("fields.xdmf", self._write_fields, loop.fields, loop.t)
        self._checkpoint(loop)  # a completed run can be extended (--set time.t_end=...)

    def _checkpoint(self, loop: LoopRun) -> None:
        """Write the series rows kept so far, then a checkpoint (which counts the rows on disk); after a
        failed output nothing is written (:class:`OutputFault`, the previous checkpoint stays)."""
        if loop.series:
            loop.guard.write("series.h5", loop.series.flush)
        loop.guard.check(loop.t, loop.step)
        self.save_state(loop.out, loop.state())
        loop.last_checkpoint_wall = time.perf_counter()
        if self.restartable:
            loop.guard.last_checkpoint = (loop.t, loop.step)

    def _write_fields(self, writer: Any, t: float) -> None:
        """One fields output, if the disk has room for it (:func:`check_room`)."""
        if (path := getattr(writer, "path", None)) is not None:  # fields.xdmf, its outputs in fields/
            check_room(path.parent, path.with_suffix(""))
        self.write_fields(writer, t)

    def _close_outputs(self, loop: LoopRun) -> None:
        """Close the writers of a run that reached its end (the last series rows); raises OutputFault."""
        for name, output in (("fields.xdmf", loop.fields), ("series.h5", loop.series)):
            if output is not None:
                loop.guard.write(name, output.close)
        loop.guard.check(loop.t, loop.step)

    def _advance(self, loop: LoopRun) -> Step:
        """Take, accept and check one step; its series row and (every output.interval steps) fields."""
        wall = time.perf_counter()
        try:
            stp = take_step(ScalarSystem(self, self.loading.update), loop.control, loop.t, loop.dt_prev)
        except StepFailure as e:
            raise SimulationError(str(e)) from None
        loop.newton_iterations += stp.total_iterations
        self.accept()
        loop.t += stp.h
        loop.step += 1
        loop.step_times.append(time.perf_counter() - wall)
        if loop.series:
            row = self.row(loop.t, stp.h, stp.t_eval, stp.iterations, stp.cutbacks, solved=True)
            loop.guard.write("series.h5", loop.series.append, row)
        interval = self.scene.output.interval
        if interval and loop.step % interval == 0:
            loop.guard.write("fields.xdmf", self._write_fields, loop.fields, loop.t)
        loop.dt_prev = stp.dt_prev
        return stp

    def make_control(self) -> StepControl:
        """The step controller of this run's one point ([time], the loading's breakpoints)."""
        tcfg = self.scene.time
        return make_control(self.scheme, [tcfg], [[*self.loading.breakpoints, *tcfg.breakpoints]], self.comm)

    def _start_control(self, control: StepControl, t: float) -> None:
        """The controller starts (a history, if it keeps one) at t from the run's state."""
        control.start(ONE, np.array([t]), ScalarSystem(self).state_function(ONE))

    def _done(self, loop: LoopRun) -> bool:
        return bool(loop.control.done(ONE, np.array([loop.t]))[0])

    def _checkpoint_if_due(self, loop: LoopRun, write: Callable[[], None] | None = None) -> None:
        """Every output.checkpoint_interval steps: a checkpoint (``write`` first, if given) unless the
        last one is less than output.checkpoint_min_seconds old, and a fresh start either way."""
        out = self.scene.output
        if not (out.checkpoint_interval and loop.step % out.checkpoint_interval == 0):
            return
        old_enough = time.perf_counter() - loop.last_checkpoint_wall >= out.checkpoint_min_seconds
        if self.comm.bcast(old_enough, root=0):  # rank 0's clock decides: the write is collective
            if write is not None:
                write()
            self._checkpoint(loop)
        # a restart from any checkpoint must repeat this run exactly: at every interval, written or not,
        # the run starts afresh (the kept Jacobian, the adaptive step history)
        self.fresh_start()
        self._start_control(loop.control, loop.t)

    def _steady(self, loop: LoopRun) -> bool:
        """Whether the run has reached a steady state (time.steady_tol, after the last breakpoint)."""
        if loop.control.steady(ONE, np.array([loop.t]), np.array([self.step_change()]))[0]:
            loop.steady = True
            log.info("steady state at t = %.6g (step change < %g)", loop.t, self.scene.time.steady_tol)
        return loop.steady

    def _stop_if_requested(self, loop: LoopRun, write: Callable[[], None] | None = None) -> None:
        """SIGTERM/SIGINT: a checkpoint (``write`` first, if given), then :class:`RunInterrupted`."""
        if (sig := loop.stop.requested(self.comm)) and not self._done(loop):
            if write is not None:
                write()
            self._checkpoint(loop)
            raise RunInterrupted(
                f"stopped by {sig} at t = {loop.t:.6g} (step {loop.step}) "
                + (
                    f"after writing a checkpoint; resume with: epimech run --restart {loop.out}"
                    if self.restartable
                    else "(this run cannot be restarted: no checkpoint)"
                )
            )

    def _finish(self, loop: LoopRun) -> None:
        """Close the outputs; run.json with the final status and timings; the last log line."""
        loop.stop.restore()
        for name, output in (("fields.xdmf", loop.fields), ("series.h5", loop.series)):
            if output is not None:  # closed already unless the run stopped; nothing after a fault
                loop.guard.write(name, output.close)
        if loop.bar is not None:
            loop.bar.close()
        wall = time.perf_counter() - loop.wall0
        times, info = loop.step_times, loop.info
        info.update(
            {
                "status": loop.status,
                "error": loop.error,
                "steps": loop.step,
                "t_final": loop.t,
                "wall_time": info.get("wall_time_before_restart", 0.0) + wall,
                "time_per_step": float(np.mean(times)) if times else None,
                "time_first_step": times[0] if times else None,  # + symbolic factorisation
                "time_per_step_after_first": float(np.mean(times[1:])) if len(times) > 1 else None,
                "newton_iterations": loop.newton_iterations,
                "cutbacks": int(loop.control.total_cutbacks[0]),
                "rejections": int(loop.control.total_rejections[0]),
                "steady": loop.steady,
            }
        )
        if metrics := self.solver_metrics():
            info["solver_metrics"] = metrics
            log.info("solver: %s", metrics["description"])
        try:
            write_json(loop.out / "run.json", info, self.comm)
        except OSError as e:  # an output fault: the error is on its way (logged below, raised by run)
            log.error("run.json not updated (it still says 'running'): %s", describe(e))
        if loop.status == "interrupted":
            log.warning("%s", loop.error)
        elif loop.error:
            log.error("run stopped: %s (outputs so far are in %s)", loop.error, loop.out)
        else:
            log.info(
                "done: %d steps, %.3g s (%.3g s/step), %d Newton iterations; output in %s",
                loop.step,
                wall,
                info["time_per_step"] or 0.0,
                loop.newton_iterations,
                loop.out,
            )

    def base_info(self) -> dict[str, Any]:
        """run.json entries every solver writes."""
        return {
            "epimech_version": __version__,
            "dolfinx_version": dolfinx.__version__,
            "python": platform.python_version(),
            "ranks": self.comm.size,
            "solver": self.scene.solver.kind,
            "scene_file": str(self.scene.path) if self.scene.path else None,
            "overrides": self.scene.overrides,
            "scene": self.scene.to_dict(),
            "loading": self.loading.info,
            "compile_time": self.setup_time,
            "command": " ".join(sys.argv),
        }
