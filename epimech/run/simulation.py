"""A run of a scene: time loop, step control, checks, outputs, logging.

:class:`SceneRun` holds the loop every solver shares; :class:`Simulation` is the 2D finite-element
run, where each step is one SNES solve of the monolithic (v, p, M) system (:mod:`epimech.discretisation.problem`);
the uniform-field run is :class:`epimech.run.homogeneous.HomogeneousRun`. Each step is tried and
judged by :func:`epimech.run.step_control.take_step`: a step whose Newton solve fails is retried with dt/2
up to ``time.max_cutbacks`` times; with ``time.adaptive`` an error estimate also rejects steps and
sets the next dt (:mod:`epimech.run.adaptive`), otherwise dt grows back by 2x per step after a
cut-back. Loading breakpoints (the end of a stretch) are hit exactly, and multistep schemes
restart there. After every step M is checked for positive-definiteness and finiteness, and the mesh
for inverted cells; a failure stops the run with a :class:`SimulationError` that names the
cause, the time and the place, after the outputs written so far are closed.
"""

from __future__ import annotations

import json
import logging
import math
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epimech import __version__
from epimech import _dolfinx  # noqa: F401
import dolfinx
import ufl
from mpi4py import MPI

from geometry import build_domain

from epimech.discretisation import jit
from epimech.run.checkpoint import (CheckpointError, LoopState, RunInterrupted, geometry_rows, read_checkpoint,
                         stop_on_signals, write_checkpoint)
from epimech.errors import EpimechError
from epimech.discretisation.failures import first_nonfinite_node, format_point
from epimech.physics.entropy import EntropyMonitor, onsager_check
from epimech.discretisation.initial_data import SampledShape, shape_from_file
from epimech.physics.couplings import entropy_production
from epimech.discretisation.diagnostics import AreaAverages, PointwiseMinimum, check_shape
from epimech.discretisation.boundaries import MeshLoading as Loading
from epimech.discretisation.boundaries import build_loading
from epimech.scene.loadings import merged_boundaries
from epimech.run.output import FieldWriter, SeriesWriter, prepare_directory, write_json
from epimech.discretisation.failures import StepResult
from epimech.discretisation.problem import StepProblem
from epimech.run.step_control import StepFailure, make_control, take_step
from epimech.scene.schema import Scene
from epimech.physics.tensors import dev, shape_anisotropy

log = logging.getLogger("epimech")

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


def elongation_tensor(M: ufl.core.expr.Expr) -> tuple[Any, Any, Any]:
    """(c, theta, c Theta) of M = M0 exp(c Theta); c Theta = (c / sinh c) M' / M0, smooth at c = 0."""
    M0, c, theta = shape_anisotropy(M)
    ratio = ufl.conditional(ufl.gt(c, 1e-6), c / ufl.sinh(c), 1.0 - c * c / 6.0)
    return c, theta, ratio * dev(M) / M0


class SceneRun:
    """The time loop shared by every solver of a scene (2D finite elements, uniform field).

    A subclass provides the state and one step: ``set_initial``, ``attempt(t, h, dt_prev)`` (one
    implicit step, returns a :class:`StepResult`), ``rollback``, ``accept``, ``row`` (one line of
    series.h5), ``check``, ``step_change`` (max |M(t+h) - M(t)| / (h |M|) of the last step),
    ``open_fields``/``write_fields`` and ``info``. :meth:`run` does step control, breakpoints,
    outputs and logging the same way for all of them.
    """

    scene: Scene
    comm: MPI.Comm
    loading: Loading
    scheme: str
    setup_time: float = 0.0
    series_buffered = False  # uniform runs keep rows in memory and write series.h5 once
    newton_label = "Newton (SNES)"  # how failures name the nonlinear solver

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

    def check(self, t: float) -> None:
        pass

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

    def describe(self) -> str:
        return ""

    @property
    def restartable(self) -> bool:
        """Whether :meth:`save_state` writes checkpoints that :meth:`load_state` can resume from."""
        return False

    def save_state(self, out: Path, state: LoopState) -> None:
        """Write a checkpoint of the run's state and ``state`` (see :mod:`epimech.run.checkpoint`)."""

    def fresh_start(self) -> None:
        """Drop what a restart could not restore (e.g. a kept Jacobian)."""

    def load_state(self, out: Path) -> LoopState:
        """Load the checkpoint in ``out``; the loop state to continue from."""
        raise CheckpointError(f"solver.kind = {self.scene['solver']['kind']!r} runs cannot be restarted")

    # --- the time loop ----------------------------------------------------------------
    def run(self, out: Path, force: bool = False, progress: bool = True, quiet: bool = False,
            observers: Sequence[Callable[[Any, float, int], None]] = (), restart: bool = False) -> RunSummary:
        """Integrate to time.t_end (or a steady state) writing into ``out``; ``quiet``: log to run.log
        only; each observer is called as ``observer(run, t, step)`` at t = 0 and after every accepted step.
        ``restart``: continue the run in ``out`` from its checkpoint (series.h5 drops the rows written
        after it, fields.xdmf the outputs) as if it had never stopped. SIGTERM/SIGINT end a run after
        the current step with a checkpoint (:class:`RunInterrupted`)."""
        comm = self.comm
        s = self.scene.data
        tcfg = s["time"]
        t_end, dt0, steady_tol = tcfg["t_end"], tcfg["dt"], tcfg["steady_tol"]
        if restart:
            info, st = self._resume(out, quiet)
        else:
            self.load_inputs()
            prepare_directory(out, comm, force)
            _configure_logging(out / "run.log", comm, stderr=not quiet)
            self.set_initial()
            info, st = self.info(), LoopState()
        log.info("epimech %s, DOLFINx %s, %d rank(s), %s, scheme %s, dt %g, t_end %g", __version__,
                 dolfinx.__version__, comm.size, self.describe(), self.scheme, dt0, t_end)
        log.info("active coefficients: %s", ", ".join(info["active_coefficients"]))
        self.log_warnings()
        run_json = out / "run.json"
        write_json(run_json, {**info, "status": "running"}, comm)

        series = (SeriesWriter(out / "series.h5", comm, {"scene": self.scene.name}, buffered=self.series_buffered,
                               flush_interval=SERIES_FLUSH_INTERVAL) if s["output"]["series"] else None)
        if series and restart:
            series.resume(st.series_rows)
        fields = self.open_fields(out, st.fields_written)
        interval, ckpt_interval = s["output"]["interval"], s["output"]["checkpoint_interval"]
        t, step, its_total, dt_prev = st.t, st.step, st.newton_iterations, st.dt_prev
        control = make_control(tcfg, self.scheme, [*self.loading.breakpoints, *tcfg["breakpoints"]], comm)
        if restart:
            control.restore(st.control)
        control.start(t, self.state)
        breakpoints = control.breakpoints

        def state() -> LoopState:
            return LoopState(t, step, dt_prev, its_total, control.state(),
                             fields.count if fields is not None else 0, step + 1 if series else 0)

        step_times: list[float] = []
        wall0 = time.perf_counter()
        bar = _progress(progress and comm.rank == 0, t_end)
        if bar and t:
            bar.update(t)
        status, error, steady = "completed", None, False
        stop = stop_on_signals()
        try:
            if series and not restart:
                series.append(self.row(0.0, 0.0, 0.0, 0, 0, solved=False))
            if not restart:
                self.write_fields(fields, 0.0)
            for obs in observers:
                obs(self, t, step)
            while not control.done(t):
                ts = time.perf_counter()
                try:
                    stp = take_step(self, control, t, dt_prev, self.loading.update)
                except StepFailure as e:
                    raise SimulationError(str(e)) from None
                its_total += stp.iterations
                h = stp.h
                self.accept()
                t_eval = t + stp.theta * h
                t += h
                step += 1
                step_times.append(time.perf_counter() - ts)
                self.check(t)
                if series:
                    series.append(self.row(t, h, t_eval, stp.result.iterations, stp.cutbacks, solved=True))
                if interval and step % interval == 0:
                    self.write_fields(fields, t)
                for obs in observers:
                    obs(self, t, step)
                # BDF2 restarts (a backward-Euler step) at a breakpoint: its history would carry the motion
                # before the kink on (a stretch held after t_stop kept moving, losing tissue area)
                dt_prev = None if control.at_breakpoint(t) else h
                if ckpt_interval and step % ckpt_interval == 0:
                    if series:
                        series.flush()  # the checkpoint counts the rows on disk
                    self.save_state(out, state())
                    # a restart from here must repeat this run exactly: both start afresh (the kept
                    # Jacobian, the adaptive step history)
                    self.fresh_start()
                    control.start(t, self.state)
                if bar:
                    bar.set_postfix_str(f"step {step}, dt {h:.3g}, Newton its {stp.result.iterations}", refresh=False)
                    bar.update(h)
                if steady_tol > 0 and all(b <= t for b in breakpoints) and self.step_change() < steady_tol:
                    steady = True
                    log.info("steady state at t = %.6g (step change < %g)", t, steady_tol)
                    break
                if (sig := stop.requested(comm)) and not control.done(t):
                    self.save_state(out, state())
                    raise RunInterrupted(f"stopped by {sig} at t = {t:.6g} (step {step}) " + (
                        f"after writing a checkpoint; resume with: epimech run --restart {out}" if self.restartable
                        else "(this run cannot be restarted: no checkpoint)"))
            if fields is not None and (fields.last_time is None or fields.last_time < t):
                self.write_fields(fields, t)
            self.save_state(out, state())  # a completed run can be extended (--set time.t_end=...)
        except RunInterrupted as e:
            status, error = "interrupted", str(e)
            raise
        except (SimulationError, KeyboardInterrupt) as e:
            status, error = "failed", str(e) or type(e).__name__
            raise
        finally:
            stop.restore()
            if fields is not None:
                fields.close()
            if series:
                series.close()
            if bar:
                bar.close()
            wall = time.perf_counter() - wall0
            info.update({
                "status": status, "error": error, "steps": step, "t_final": t,
                "wall_time": info.get("wall_time_before_restart", 0.0) + wall,
                "time_per_step": float(np.mean(step_times)) if step_times else None,
                "time_first_step": step_times[0] if step_times else None,  # + symbolic factorisation
                "time_per_step_after_first": float(np.mean(step_times[1:])) if len(step_times) > 1 else None,
                "newton_iterations": its_total, "cutbacks": control.total_cutbacks,
                "rejections": control.total_rejections, "steady": steady,
            })
            write_json(run_json, info, comm)
            if status == "interrupted":
                log.warning("%s", error)
            elif error:
                log.error("run stopped: %s (outputs so far are in %s)", error, out)
            else:
                log.info("done: %d steps, %.3g s (%.3g s/step), %d Newton iterations; output in %s",
                         step, wall, info["time_per_step"] or 0.0, its_total, out)
        return RunSummary(out, step, t, its_total, control.total_cutbacks, info["wall_time"], info)

    def log_warnings(self) -> None:
        """Warnings about the scene, logged at the start of a run."""

    def _resume(self, out: Path, quiet: bool) -> tuple[dict[str, Any], LoopState]:
        """Load the checkpoint of ``out``; the run's info with this restart recorded."""
        comm = self.comm
        if not (out / "run.json").is_file():
            raise CheckpointError(f"'{out}' is not a run directory (no run.json)")
        _configure_logging(out / "run.log", comm, stderr=not quiet, append=True)
        st = self.load_state(out)
        info = comm.bcast(json.loads((out / "run.json").read_text()) if comm.rank == 0 else None, root=0)
        restarts = info.get("restarts", [])
        restarts.append({"t": st.t, "step": st.step, "previous_status": info.get("status"),
                         "previous_t_final": info.get("t_final"), "ranks": comm.size,
                         "overrides": self.scene.overrides, "command": " ".join(sys.argv)})
        info.update({"restarts": restarts, "ranks": comm.size, "scene": self.scene.to_dict(),
                     "wall_time_before_restart": info.get("wall_time") or 0.0})
        log.info("restart %d from the checkpoint at t = %.6g (step %d); the previous run was '%s' at t = %s",
                 len(restarts), st.t, st.step, info.get("status"), info.get("t_final"))
        return info, st

    def base_info(self) -> dict[str, Any]:
        """run.json entries every solver writes."""
        return {
            "epimech_version": __version__, "dolfinx_version": dolfinx.__version__,
            "python": platform.python_version(), "ranks": self.comm.size,
            "solver": self.scene["solver"]["kind"],
            "scene_file": str(self.scene.path) if self.scene.path else None,
            "overrides": self.scene.overrides, "scene": self.scene.to_dict(),
            "loading": self.loading.info, "compile_time": self.setup_time,
            "command": " ".join(sys.argv),
        }


def state_row(t: float, dt: float, t_eval: float, its: int, cutbacks: int, *, c: float, elongation: np.ndarray,
              M: np.ndarray, step: Mapping[str, Any] | None, area: float, shape: Any) -> dict[str, Any]:
    """One series.h5 row (the output contract); ``step`` holds grad_v, sigma, Dr, entropy_production
    of the step just taken, evaluated at t_eval = t_n + theta dt (None before the first step)."""
    nan22 = np.full((2, 2), np.nan)
    return {
        "t": t, "dt": dt, "t_eval": t_eval, "c": float(c),
        "theta": _angle(elongation),
        "elongation": elongation, "M": M,
        "grad_v": step["grad_v"] if step else nan22, "sigma": step["sigma"] if step else nan22,
        "Dr": step["Dr"] if step else nan22,
        "entropy_production": float(step["entropy_production"]) if step else np.nan,
        "area": float(area), "min_eig_M": shape.min_eigenvalue,
        "det_M_min": shape.det_min, "det_M_max": shape.det_max,
        "newton_iterations": int(its), "cutbacks": int(cutbacks),
    }


class Simulation(SceneRun):
    """A scene in 2D finite elements; :meth:`run` integrates it in time and writes the outputs."""

    def __init__(self, scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD, jit_options: dict | None = None) -> None:
        t0 = time.perf_counter()
        self.scene = scene
        self.comm = comm
        s = scene.data
        self.base_dir = scene.path.parent if scene.path is not None else Path.cwd()
        self.domain = build_domain(s["geometry"], comm, base_dir=self.base_dir)
        mesh = self.domain.mesh
        self.loading = build_loading(mesh, loading=scene.loading)
        entries = merged_boundaries(self.loading.spec, scene.boundaries, scene.loading.type)
        self.companion = None  # the uniform run that feeds the Eulerian inflow condition
        disc = s["discretisation"]
        if disc["frame"] == "eulerian" and disc["inflow_M"] == "homogeneous":
            if self.loading.homogeneous is None:
                raise SimulationError(f"discretisation.inflow_M = 'homogeneous' needs a loading with a uniform "
                                      f"solution (loading.type = {s['loading']['type']!r} has none); use 'initial'")
            from epimech.run.homogeneous import HomogeneousRun
            self.companion = HomogeneousRun(scene)
        self.problem = pb = StepProblem(
            self.domain, model=scene.model, signal=scene.signal, discretisation=scene.discretisation,
            solver=scene.solver, scheme=scene.time.scheme, boundaries=entries, constants=self.loading.constants,
            jit_options=jit_options, points=self.loading.points, periodic_x=self.loading.periodic_x)
        self.geometry0 = geometry_rows(mesh).copy()  # the mesh as built, to check a checkpoint against
        self.scheme = s["time"]["scheme"]

        # Diagnostics. The state (M, c, theta, area) is averaged at the end of the step, on the moved
        # mesh; the rates and stresses (grad v, sigma, D_r, T s_dot) are those the step solved for, at
        # the scheme's evaluation point t_n + theta dt (t_{n+1/2} for the midpoint rule), averaged over
        # the evaluation configuration before the mesh moves.
        v, p, M1 = pb.v, pb.p, pb.M1
        c, theta, cT = elongation_tensor(M1)
        self.state_averages = AreaAverages(mesh, {"c": c, "elongation": cT, "M": M1})
        fl = pb.fluxes
        ts = entropy_production(fl.D, fl.sigma_p, fl.sigma_e, fl.Dr)
        self.rate_averages = AreaAverages(
            mesh, {"grad_v": pb.L, "sigma": pb.sigma, "Dr": fl.Dr, "entropy_production": ts},
            volume_factor=pb.frame.volume_factor())
        self.entropy_minimum = PointwiseMinimum(mesh, ts, pb.frame.position())
        self.entropy_monitor = EntropyMonitor(onsager_check(self.scene.model_values(), pb.incompressible))
        self.region_cells = {r: self.domain.region_cells(r) for r in self.domain.regions}
        self._rates: dict[str, Any] | None = None
        self._shape: SampledShape | None = None
        # fields: the step's v on the end-of-step mesh, with expressions of x, t evaluated there, at t_n + dt
        end_model = pb.model_at(ufl.SpatialCoordinate(mesh), pb.sc.t + pb.sc.dt)
        fl_end = end_model.fluxes(ufl.grad(v), M1)
        sigma = fl_end.stress(p)
        ts_end = entropy_production(fl_end.D, fl_end.sigma_p, fl_end.sigma_e, fl_end.Dr)
        self.quantities = {"c": c, "elongation": cT, "M": M1, "sigma": sigma, "Dr": fl_end.Dr}

        # output fields
        P1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
        P1v = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))
        P1t = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2, 2)))
        DG0t = dolfinx.fem.functionspace(mesh, ("DG", 0, (2, 2)))
        spec = [("v", P1v, v), ("M", P1t, M1), ("c", P1, c), ("theta", P1, theta),
                ("sigma", DG0t, sigma), ("Dr", DG0t, fl_end.Dr),
                ("entropy_production", dolfinx.fem.functionspace(mesh, ("DG", 0)), ts_end)]
        if p is not None:
            spec.insert(1, ("p", P1, p))
        self.fields = []
        for name, V, e in spec:
            f = dolfinx.fem.Function(V, name=name)
            self.fields.append((f, jit.expression(e, V.element.interpolation_points, comm=mesh.comm)))
        self.setup_time = time.perf_counter() - t0

    # ------------------------------------------------------------------------------------
    def load_inputs(self) -> None:
        self._shape = self.initial_shape()

    def initial_shape(self) -> SampledShape | None:
        """The initial M from [initial] (None: isotropic M0 I)."""
        ini = self.scene.data["initial"]
        if ini["M"] != "file":
            return None
        path = Path(ini["file"])
        return shape_from_file(path if path.is_absolute() else self.base_dir / path)

    def set_initial(self) -> None:
        self.problem.set_initial(self.scene["model"]["M0"], self._shape)
        if self.companion is not None:
            self.companion.set_initial()

    def attempt(self, t: float, h: float, dt_prev: float | None) -> StepResult:
        pb = self.problem
        if self.companion is not None:
            res = self.companion.attempt(t, h, dt_prev)
            if not res.converged:
                return res
            pb.set_inflow(self.companion.M_n, self.companion.M1)
        pb.prepare(t, h, dt_prev)
        return pb.solve()

    def rollback(self) -> None:
        self.problem.rollback()
        if self.companion is not None:
            self.companion.rollback()

    def accept(self) -> None:
        self._rates = self.rates()  # before the mesh moves: on x_e
        self.problem.accept()
        if self.companion is not None:
            self.companion.accept()

    def step_change(self) -> float:
        return self.problem.step_change()

    def state(self) -> list[np.ndarray]:
        return self.problem.state()

    def step_state(self) -> list[np.ndarray]:
        return self.problem.step_state()

    def open_fields(self, out: Path, start: int = 0) -> FieldWriter:
        return FieldWriter(out / "fields.xdmf", self.domain.mesh, start=start)

    def write_fields(self, writer: FieldWriter, t: float) -> None:
        for f, e in self.fields:
            f.interpolate(e)
        writer.write(t, [f for f, _ in self.fields])

    def rates(self) -> dict[str, Any]:
        """Rate/stress averages of the step just solved, over the domain and each region (call before
        the mesh moves)."""
        r = self.rate_averages()
        ts_min, where = self.entropy_minimum()
        sc = self.problem.sc
        t_eval = float(sc.t.value + sc.alpha.value * sc.dt.value)
        if msg := self.entropy_monitor.observe(t_eval, ts_min, where, float(r["entropy_production"])):
            log.warning(msg)
        out: dict[str, Any] = {"grad_v": r["grad_v"], "sigma": r["sigma"], "Dr": r["Dr"],
                               "entropy_production": float(r["entropy_production"]),
                               "entropy_production_min": ts_min}
        for name, ar in self.rate_averages.by_region(self.region_cells).items():
            out.update({f"regions/{name}/sigma": ar["sigma"], f"regions/{name}/Dr": ar["Dr"]})
        return out

    def row(self, t: float, dt: float, t_eval: float, its: int, cutbacks: int, solved: bool) -> dict[str, Any]:
        a = self.state_averages()
        rates = self._rates if solved else None
        if rates is None:  # the initial row: nothing solved yet
            nan22 = np.full((2, 2), np.nan)
            rates = {f"regions/{r}/{k}": nan22 for r in self.region_cells for k in ("sigma", "Dr")}
        regions: dict[str, Any] = {}
        for r, ar in self.state_averages.by_region(self.region_cells).items():
            regions.update({f"regions/{r}/area": float(ar["area"]), f"regions/{r}/c": float(ar["c"]),
                            f"regions/{r}/theta": _angle(ar["elongation"]),
                            f"regions/{r}/elongation": ar["elongation"]})
        row = state_row(t, dt, t_eval, its, cutbacks, c=a["c"], elongation=a["elongation"], M=a["M"],
                        step=self._rates if solved else None, area=a["area"], shape=check_shape(self.problem.M_n))
        row["entropy_production_min"] = rates.get("entropy_production_min", np.nan)
        row.update({k: v for k, v in rates.items() if k.startswith("regions/")})
        row.update(regions)
        return row

    def check(self, t: float) -> None:
        chk = check_shape(self.problem.M_n)
        if not chk.finite:
            x = first_nonfinite_node(self.problem.M_n)
            raise SimulationError(f"NaN or Inf in M at t = {t:.6g}" + (f", x = {format_point(x)}" if x is not None else ""))
        if chk.min_eigenvalue <= 0.0:
            x = ", ".join(f"{c:.4g}" for c in chk.where)
            raise SimulationError(f"M lost positive-definiteness at t = {t:.6g}, x = ({x}): smallest "
                                  f"eigenvalue {chk.min_eigenvalue:.3e}")
        amin, where = self.problem.frame.check_orientation()
        glob = self.comm.allreduce((amin, self.comm.rank), op=MPI.MINLOC)
        if glob[0] <= 0.0:
            where = self.comm.bcast(where, root=glob[1])
            x = ", ".join(f"{c:.4g}" for c in where)
            raise SimulationError(f"a mesh cell inverted at t = {t:.6g} near x = ({x}) (Lagrangian frame): "
                                  "reduce time.dt or refine the mesh")

    def describe(self) -> str:
        return (f"{self.problem.num_dofs} dofs, {self.problem.frame.name} frame, "
                f"formulation {self.problem.formulation.name}")

    def log_warnings(self) -> None:
        if not self.entropy_monitor.check.unconditional:
            log.warning("entropy production: %s", self.entropy_monitor.check.describe())

    @property
    def restartable(self) -> bool:
        return self.companion is None  # the uniform companion's state is not checkpointed

    def fresh_start(self) -> None:
        self.problem.jacobian_policy.invalidate()

    def save_state(self, out: Path, state: LoopState) -> None:
        if not self.restartable:
            return
        write_checkpoint(out, self.problem, state, self.scene.to_dict(), self.geometry0, self.scene.path)
        log.info("checkpoint at t = %.6g (step %d)", state.t, state.step)

    def load_state(self, out: Path) -> LoopState:
        if self.companion is not None:
            raise CheckpointError("an Eulerian run with discretisation.inflow_M = 'homogeneous' cannot be restarted "
                                  "(its uniform companion run is not checkpointed)")
        st = read_checkpoint(out, self.problem, self.geometry0)
        iso = self.scene["model"]["M0"] * np.eye(2)
        self.problem.set_inflow(iso, iso)  # as set_initial: the Eulerian inflow state (inflow_M = 'initial')
        return st

    def info(self) -> dict[str, Any]:
        pb = self.problem
        return {
            **self.base_info(),
            "dofs": pb.num_dofs, "cells": self.domain.mesh.topology.index_map(2).size_global,
            "frame": pb.frame.name, "active_coefficients": pb.model.info["active"],
            "pressure_pinned": pb.pressure_pinned, "constraints": pb.constraint_info,
            "petsc_options": pb.petsc_options,
        }


def _angle(cT: np.ndarray) -> float:
    """Major-axis angle of a (mean) elongation tensor c Theta."""
    return 0.5 * math.atan2(cT[0, 1], cT[0, 0])


def _progress(enabled: bool, total: float):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="t", file=sys.stderr, dynamic_ncols=True,
                mininterval=0.5 if sys.stderr.isatty() else 10.0,
                bar_format="{l_bar}{bar}| t={n:.3g}/{total:.3g} [{elapsed}<{remaining}{postfix}]")


def _configure_logging(path: Path, comm: MPI.Comm, stderr: bool = True, append: bool = False) -> None:
    """INFO to run.log (appended to on a restart) and (unless ``stderr`` is false) to stderr, on rank 0 only."""
    log.setLevel(logging.INFO)
    for h in list(log.handlers):
        log.removeHandler(h)
        h.close()
    log.propagate = False
    if comm.rank != 0:
        log.addHandler(logging.NullHandler())
        return
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(message)s")
    fh = logging.FileHandler(path, mode="a" if append else "w")
    fh.setFormatter(fmt)
    log.addHandler(fh)
    if stderr:
        sh = logging.StreamHandler(sys.stderr)
        sh.setFormatter(logging.Formatter("epimech: %(message)s"))
        log.addHandler(sh)
