"""The run of a solver into a directory, and the time loop of a solver that takes one step at a time.

:func:`run_solver` runs any :class:`epimech.run.stepping.solver.RunSolver` (the 2D finite-element
run :class:`epimech.run.fem.simulation.Simulation`, the uniform-field run
:class:`epimech.run.uniform.run.UniformRun`) into a directory: the lock, run.json
(:class:`epimech.run.output.record.RunRecord`), the log, series.h5, fields.xdmf, checkpoints, restart
and SIGTERM/SIGINT are the same for every solver, held by one :class:`TimeLoop`. The solver
integrates (``solver.integrate(loop, ...)``); a solver of one implicit step at a time does it with
:func:`integrate_steps`, where each step is tried, judged and retried by
:func:`epimech.run.stepping.stepper.take_step`: a step whose Newton solve fails, or whose end state
is inadmissible (M not SPD, an inverted cell), is retried with dt/2 up to ``time.max_cutbacks``
times; with ``time.adaptive`` an error estimate also rejects steps and sets the next dt
(:mod:`epimech.run.stepping.adaptive`). Loading breakpoints (the end of a stretch) are hit exactly,
and multistep schemes restart there. A step that cannot be made stops the run with a
:class:`SimulationError` that names the cause, the time and the place, after the outputs written
so far are closed.

The run's log (INFO and above, on rank 0) goes to ``run.log`` in its directory through a handler
that is attached to the ``epimech`` package logger for the duration of the run only
(:func:`run_log`); where else the records go is for the application to configure (the CLI shows
them on rank 0's stderr).
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech import (
    __version__,
    _dolfinx,  # noqa: F401
)
from epimech.errors import EpimechError
from epimech.run.collective import on_root
from epimech.run.output.checkpoint import CheckpointError, LoopState, RunInterrupted, StopRequest, stop_on_signals
from epimech.run.output.faults import OutputFault, OutputGuard, check_room, describe
from epimech.run.output.lock import OutputLock
from epimech.run.output.record import RunRecord, read_run_json
from epimech.run.output.writers import SeriesWriter, write_json
from epimech.run.stepping.control import StepControl, StepFailure
from epimech.run.stepping.solver import Observer, RunSolver, StepSolver
from epimech.run.stepping.stepper import ONE, ScalarSystem, Step, one_point, take_step

import dolfinx
from mpi4py import MPI

log = logging.getLogger(__name__)

#: The logger whose records a run writes to its run.log (the package's: every module logs below it).
PACKAGE_LOGGER = "epimech"
RUN_LOG_FORMAT = "%(asctime)s %(levelname)s %(message)s"

#: series.h5 is written at most this often (seconds; rows in between are buffered)
SERIES_FLUSH_INTERVAL = 1.0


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
class TimeLoop:
    """One run of a solver: its outputs, step control, counters, and what every run does between
    steps (a checkpoint when due, a stop on request, the series rows)."""

    solver: RunSolver
    out: Path
    record: RunRecord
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

    def done(self) -> bool:
        return bool(self.control.done(ONE, np.array([self.t]))[0])

    def write_row(self, row: dict[str, Any]) -> None:
        """One series.h5 row (nothing without series)."""
        if self.series:
            self.guard.write("series.h5", self.series.append, row)

    def write_fields(self) -> None:
        """One fields output at t, if the disk has room for it (:func:`check_room`)."""
        if self.fields is None:
            return

        def write(writer: Any, t: float) -> None:
            if (path := getattr(writer, "path", None)) is not None:  # fields.xdmf, its outputs in fields/
                check_room(path.parent, path.with_suffix(""))
            self.solver.write_fields(writer, t)

        self.guard.write("fields.xdmf", write, self.fields, self.t)

    def start_control(self) -> None:
        """The controller starts (a history, if it keeps one) at t from the solver's state."""
        self.control.start(ONE, np.array([self.t]), lambda: one_point(self.solver.state()))

    def checkpoint(self) -> None:
        """Write the series rows kept so far, then a checkpoint (which counts the rows on disk); after a
        failed output nothing is written (:class:`OutputFault`, the previous checkpoint stays)."""
        if self.series:
            self.guard.write("series.h5", self.series.flush)
        self.guard.check(self.t, self.step)
        self.solver.save_state(self.out, self.state())
        self.last_checkpoint_wall = time.perf_counter()
        if self.solver.restartable:
            self.guard.last_checkpoint = (self.t, self.step)

    def checkpoint_if_due(self) -> None:
        """Every output.checkpoint_interval steps: a checkpoint unless the last one is less than
        output.checkpoint_min_seconds old, and a fresh start either way."""
        out = self.solver.scene.output
        if not (out.checkpoint_interval and self.step % out.checkpoint_interval == 0):
            return
        old_enough = time.perf_counter() - self.last_checkpoint_wall >= out.checkpoint_min_seconds
        if self.solver.comm.bcast(old_enough, root=0):  # rank 0's clock decides: the write is collective
            self.checkpoint()
        # a restart from any checkpoint must repeat this run exactly: at every interval, written or not,
        # the run starts afresh (the kept Jacobian, the adaptive step history)
        self.solver.fresh_start()
        self.start_control()

    def stop_if_requested(self) -> None:
        """SIGTERM/SIGINT: a checkpoint, then :class:`RunInterrupted`."""
        if (sig := self.stop.requested(self.solver.comm)) and not self.done():
            self.checkpoint()
            raise RunInterrupted(
                f"stopped by {sig} at t = {self.t:.6g} (step {self.step}) "
                + (
                    f"after writing a checkpoint; resume with: epimech run --restart {self.out}"
                    if self.solver.restartable
                    else "(this run cannot be restarted: no checkpoint)"
                )
            )

    def reached_steady(self) -> None:
        self.steady = True
        log.info("steady state at t = %.6g (step change < %g)", self.t, self.solver.scene.time.steady_tol)

    def close_outputs(self, check: bool = True) -> None:
        """Close the writers (the last series rows; nothing after a fault); ``check``: raise the
        :class:`OutputFault` of a failed write."""
        for name, output in (("fields.xdmf", self.fields), ("series.h5", self.series)):
            if output is not None:
                self.guard.write(name, output.close)
        if check:
            self.guard.check(self.t, self.step)


def run_solver(
    solver: RunSolver,
    out: Path,
    force: bool = False,
    progress: bool = True,
    quiet: bool = False,
    observers: Sequence[Observer] = (),
    restart: bool = False,
) -> RunSummary:
    """Integrate to time.t_end (or a steady state) writing into ``out``; ``quiet``: log to run.log
    only; each observer is called as ``observer(solver, t, step)`` at t = 0 and after every accepted
    step. ``restart``: continue the run in ``out`` from its checkpoint (series.h5 drops the rows
    written after it, fields.xdmf the outputs) as if it had never stopped. SIGTERM/SIGINT end a run
    after the current step with a checkpoint (:class:`RunInterrupted`)."""
    if solver.closed:
        raise SimulationError("this run was closed: create a new one to run again")
    with _locked(solver, out, force, restart), run_log(out / "run.log", solver.comm, append=restart, quiet=quiet):
        record, st = _resume(solver, out) if restart else _start(solver)
        loop = _open(solver, out, record, st, restart, progress)
        try:
            solver.integrate(loop, observers, not restart)
            loop.close_outputs()
        except RunInterrupted as e:
            loop.status, loop.error = "interrupted", str(e)
            raise
        except (EpimechError, KeyboardInterrupt) as e:
            loop.status, loop.error = "failed", str(e) or type(e).__name__
            raise
        finally:
            _finish(loop)
    info = loop.record.to_json()
    cutbacks = int(loop.control.total_cutbacks[0])
    return RunSummary(out, loop.step, loop.t, loop.newton_iterations, cutbacks, info["wall_time"], info)


def _locked(solver: RunSolver, out: Path, force: bool, restart: bool) -> OutputLock:
    """The run directory, locked for this run (:mod:`epimech.run.output.lock`): a fresh one (an
    earlier run's emptied with ``force``) or, on a restart, the run's own."""
    if restart:
        if not (out / "run.json").is_file():
            raise CheckpointError(f"'{out}' is not a run directory (no run.json)")
        return OutputLock(out, solver.comm).take()
    solver.load_inputs()  # before the directory is touched: a bad input file loses nothing
    return OutputLock(out, solver.comm).create(force)


def _start(solver: RunSolver) -> tuple[RunRecord, LoopState]:
    """A fresh run: the initial state; the run's record and the loop state at t = 0."""
    solver.set_initial()
    record = RunRecord.of_run(
        solver.scene,
        loading=solver.loading.info,
        compile_time=solver.setup_time,
        ranks=solver.comm.size,
        solver=solver.record(),
    )
    return record, LoopState()


def _resume(solver: RunSolver, out: Path) -> tuple[RunRecord, LoopState]:
    """Load the checkpoint of ``out``; the run's record with this restart in it."""
    comm, scene = solver.comm, solver.scene
    st = solver.load_state(out)
    record = on_root(comm, lambda: read_run_json(out))
    entry = {
        "t": st.t,
        "step": st.step,
        "ranks": comm.size,
        "overrides": scene.overrides,
        "command": " ".join(sys.argv),
    }
    record.restart(entry, scene=scene, ranks=comm.size)
    log.info(
        "restart %d from the checkpoint at t = %.6g (step %d); the previous run was '%s' at t = %s",
        len(record.restarts),
        st.t,
        st.step,
        record.restarts[-1]["previous_status"],
        record.restarts[-1]["previous_t_final"],
    )
    return record, st


def _open(solver: RunSolver, out: Path, record: RunRecord, st: LoopState, restart: bool, progress: bool) -> TimeLoop:
    """Log the header, open run.json, series.h5, the fields and the step control at ``st``."""
    comm, scene = solver.comm, solver.scene
    tcfg = scene.time
    log.info(
        "epimech %s, DOLFINx %s, %d rank(s), %s, scheme %s, dt %g, t_end %g",
        __version__,
        dolfinx.__version__,
        comm.size,
        solver.describe(),
        solver.scheme.name,
        tcfg.dt,
        tcfg.t_end,
    )
    if record.solver_record is not None:
        log.info("active coefficients: %s", ", ".join(record.solver_record.active_coefficients))
    solver.log_warnings()
    guard = OutputGuard(out, comm, solver.restartable)
    if restart:
        guard.last_checkpoint = (st.t, st.step)
    record.status, record.error = "running", None
    guard.write("run.json", write_json, out / "run.json", record.to_json(), comm)
    guard.check(st.t, st.step)
    series = None
    if scene.output.series:
        meta = {"scene": scene.name}
        series = SeriesWriter(
            out / "series.h5", comm, meta, buffered=solver.series_buffered, flush_interval=SERIES_FLUSH_INTERVAL
        )
    if series and restart:
        series.resume(st.series_rows)
    opened: list[Any] = []  # the field writer (its files: fields/, view.py), if it can be made
    guard.write("fields.xdmf", lambda: opened.append(solver.open_fields(out, st.fields_written)))
    try:
        guard.check(st.t, st.step)
    except OutputFault as e:  # run.json said 'running': say why not, if it can still be written
        record.status, record.error = "failed", str(e)
        with contextlib.suppress(OSError):
            write_json(out / "run.json", record.to_json(), comm)
        raise
    control = solver.make_control()
    if restart:
        control.restore(st.control)
    bar = _progress_bar(progress and comm.rank == 0, tcfg.t_end)
    if bar and st.t:
        bar.update(st.t)
    loop = TimeLoop(solver, out, record, control, series, opened[0], bar, stop_on_signals(), guard)
    loop.t, loop.step, loop.newton_iterations, loop.dt_prev = st.t, st.step, st.newton_iterations, st.dt_prev
    loop.start_control()
    return loop


def _finish(loop: TimeLoop) -> None:
    """Close the outputs; run.json with the final status and timings; the last log line."""
    loop.stop.restore()
    loop.close_outputs(check=False)  # closed already unless the run stopped
    if loop.bar is not None:
        loop.bar.close()
    wall = time.perf_counter() - loop.wall0
    times, r, solver = loop.step_times, loop.record, loop.solver
    r.status, r.error, r.steps, r.t_final, r.steady = loop.status, loop.error, loop.step, loop.t, loop.steady
    r.wall_time = (r.wall_time_before_restart or 0.0) + wall
    r.time_per_step = float(np.mean(times)) if times else None
    r.time_first_step = times[0] if times else None
    r.time_per_step_after_first = float(np.mean(times[1:])) if len(times) > 1 else None
    r.newton_iterations = loop.newton_iterations
    r.cutbacks, r.rejections = int(loop.control.total_cutbacks[0]), int(loop.control.total_rejections[0])
    if metrics := solver.solver_metrics():
        r.solver_metrics = metrics
        log.info("solver: %s", metrics["description"])
    try:
        write_json(loop.out / "run.json", r.to_json(), solver.comm)
    except OSError as e:  # an output fault: the error is on its way (logged below, raised by run)
        log.error("run.json not updated (it still says 'running'): %s", describe(e))
    if loop.status == "interrupted":
        log.warning("%s", loop.error)
    elif loop.error:
        log.error("run stopped: %s (outputs so far are in %s)", loop.error, loop.out)
    else:
        per_step = r.time_per_step or 0.0
        log.info(
            "done: %d steps, %.3g s (%.3g s/step), %d Newton iterations; output in %s",
            loop.step,
            wall,
            per_step,
            loop.newton_iterations,
            loop.out,
        )


def integrate_steps(loop: TimeLoop, solver: StepSolver, observers: Sequence[Observer], first_outputs: bool) -> None:
    """The time loop of a solver of one implicit step at a time, from the outputs at its start to the
    last fields and the final checkpoint."""
    if first_outputs:
        loop.write_row(solver.row(0.0, 0.0, 0.0, 0, 0, solved=False))
        loop.write_fields()
        loop.guard.check(loop.t, loop.step)
    for obs in observers:
        obs(solver, loop.t, loop.step)
    while not loop.done():
        stp = _advance(loop, solver)
        for obs in observers:
            obs(solver, loop.t, loop.step)
        loop.guard.check(loop.t, loop.step)
        loop.checkpoint_if_due()
        if loop.bar:
            postfix = f"step {loop.step}, dt {stp.h:.3g}, Newton its {stp.iterations}"
            loop.bar.set_postfix_str(postfix, refresh=False)
            loop.bar.update(stp.h)
        if loop.control.steady(ONE, np.array([loop.t]), np.array([solver.step_change()]))[0]:
            loop.reached_steady()
            break
        loop.stop_if_requested()
    if loop.fields is not None and (loop.fields.last_time is None or loop.fields.last_time < loop.t):
        loop.write_fields()
    loop.checkpoint()  # a completed run can be extended (--set time.t_end=...)


def _advance(loop: TimeLoop, solver: StepSolver) -> Step:
    """Take, accept and check one step; its series row and (every output.interval steps) fields."""
    wall = time.perf_counter()
    try:
        stp = take_step(ScalarSystem(solver, solver.loading.update), loop.control, loop.t, loop.dt_prev)
    except StepFailure as e:
        raise SimulationError(str(e)) from None
    loop.newton_iterations += stp.total_iterations
    solver.accept()
    loop.t += stp.h
    loop.step += 1
    loop.step_times.append(time.perf_counter() - wall)
    loop.write_row(solver.row(loop.t, stp.h, stp.t_eval, stp.iterations, stp.cutbacks, solved=True))
    interval = solver.scene.output.interval
    if interval and loop.step % interval == 0:
        loop.write_fields()
    loop.dt_prev = stp.dt_prev
    return stp
