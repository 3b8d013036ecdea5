"""The 2D finite-element run of a scene: each step is one SNES solve of the monolithic (v, p, M)
system (:mod:`epimech.discretisation.problem`), driven by the shared time loop
(:func:`epimech.run.stepping.loop.run_solver`, :func:`~epimech.run.stepping.loop.integrate_steps`).

The end state of every solved step is checked before it is accepted: M for positive-definiteness
and finiteness, the moved mesh for inverted cells; a failure is a cut-back (a retry with dt/2,
within ``time.max_cutbacks``) and then a named stop.

The solver holds collective PETSc objects (SNES, KSP, the MUMPS factor): :meth:`Simulation.close`
(or leaving ``with Simulation(...) as sim:``) destroys them on every rank at the same point, so
that work done afterwards on rank 0 alone cannot deadlock in a teardown that the other ranks'
garbage collectors reach at other times.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation import jit
from epimech.discretisation.boundaries import build_loading
from epimech.discretisation.diagnostics import AreaAverages, PointwiseMinimum, check_shape
from epimech.discretisation.initial_data import SampledShape, shape_from_file
from epimech.discretisation.problem import StepProblem
from epimech.discretisation.solvers.failures import StepResult, first_nonfinite_node, format_point
from epimech.physics.entropy import EntropyMonitor, onsager_check
from epimech.physics.tensors import elongation_tensor, tensor_3x3
from epimech.run.output.checkpoint import LoopState, geometry_rows, read_arrays, read_checkpoint, write_checkpoint
from epimech.run.output.record import SolverRecord
from epimech.run.output.writers import FieldWriter, mean_angle, state_row
from epimech.run.paraview.view_script import region_names, write_view_script
from epimech.run.stepping.base import SolverBase
from epimech.run.stepping.loop import SimulationError, TimeLoop, integrate_steps
from epimech.run.stepping.solver import Observer
from epimech.scene.loadings import merged_boundaries
from epimech.scene.schema import Scene
from geometry import build_domain

import dolfinx
import ufl
from mpi4py import MPI

log = logging.getLogger(__name__)


class Simulation(SolverBase):
    """A scene in 2D finite elements; :meth:`run` integrates it in time and writes the outputs.

    Use it as ``with Simulation(scene, comm) as sim: sim.run(out)`` (or call :meth:`close` on every
    rank) before work that only some ranks do."""

    def __init__(self, scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD, jit_options: dict | None = None) -> None:
        t0 = time.perf_counter()
        self.scene = scene
        self.comm = comm
        self.base_dir = scene.path.parent if scene.path is not None else Path.cwd()
        self.domain = build_domain(scene.geometry, comm, base_dir=self.base_dir)
        mesh = self.domain.mesh
        self.loading = build_loading(mesh, loading=scene.loading)
        entries = merged_boundaries(self.loading.spec, scene.boundaries, scene.loading.type)
        self.companion = None  # the uniform run that feeds the Eulerian inflow condition
        disc = scene.discretisation
        if disc.frame == "eulerian" and disc.inflow_M == "uniform":
            if self.loading.uniform is None:
                raise SimulationError(
                    f"discretisation.inflow_M = 'uniform' needs a loading with a uniform "
                    f"solution (loading.type = {scene.loading.type!r} has none); use 'initial'"
                )
            from epimech.run.uniform.run import UniformCompanion

            self.companion = UniformCompanion(scene)
        self.problem = StepProblem(
            self.domain,
            model=scene.model,
            signal=scene.signal,
            discretisation=scene.discretisation,
            solver=scene.solver,
            scheme=scene.time.scheme,
            boundaries=entries,
            constants=self.loading.constants,
            jit_options=jit_options,
            points=self.loading.points,
            periodic_x=self.loading.periodic_x,
        )
        self.geometry0 = geometry_rows(mesh).copy()  # the mesh as built, to check a checkpoint against
        self.scheme = self.problem.scheme
        self._set_up_diagnostics()
        self._set_up_fields()
        self._rates: dict[str, Any] | None = None
        self._shape: SampledShape | None = None
        self.setup_time = time.perf_counter() - t0

    def _set_up_diagnostics(self) -> None:
        """The series.h5 averages. The state (M, c, theta, area) is averaged at the end of the step,
        on the moved mesh; the rates and stresses (grad v, sigma, D_r, T s_dot of Eq. 11) are those the
        step solved for, at the scheme's evaluation point t_n + theta dt (t_{n+1/2} for the midpoint
        rule), averaged over the evaluation configuration before the mesh moves."""
        pb, mesh = self.problem, self.domain.mesh
        c, _, cT = elongation_tensor(pb.M1)
        self.state_averages = AreaAverages(mesh, {"c": c, "elongation": cT, "M": pb.M1})
        entropy = pb.model.entropy_production(pb.L, pb.M_e)
        self.rate_averages = AreaAverages(
            mesh,
            {"grad_v": pb.L, "sigma": pb.sigma, "Dr": pb.fluxes.Dr, "entropy_production": entropy},
            volume_factor=pb.frame.volume_factor(),
        )
        self.entropy_minimum = PointwiseMinimum(mesh, entropy, pb.frame.position())
        self.entropy_monitor = EntropyMonitor(onsager_check(self.scene.model.coefficient_values(), pb.incompressible))
        self.region_cells = {r: self.domain.region_cells(r) for r in self.domain.regions}

    def _set_up_fields(self) -> None:
        """fields.xdmf: the step's v on the end-of-step mesh, with expressions of x, t evaluated there,
        at t_n + dt; ``quantities``: the same UFL expressions, for observers."""
        pb, mesh = self.problem, self.domain.mesh
        v, p, M1 = pb.v, pb.p, pb.M1
        c, angle, cT = elongation_tensor(M1)
        end_model = pb.model_at(ufl.SpatialCoordinate(mesh), pb.sc.t + pb.sc.dt)
        L_end = ufl.grad(v)
        fl_end = end_model.fluxes(L_end, M1)
        sigma = fl_end.stress(p)
        self.quantities = {"c": c, "elongation": cT, "M": M1, "sigma": sigma, "Dr": fl_end.Dr}
        P1 = dolfinx.fem.functionspace(mesh, ("Lagrange", 1))
        P1v = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (2,)))
        P1t = dolfinx.fem.functionspace(mesh, ("Lagrange", 1, (3, 3)))  # tensors as ParaView reads them
        DG0t = dolfinx.fem.functionspace(mesh, ("DG", 0, (3, 3)))
        spec = [
            ("v", P1v, v),
            ("M", P1t, tensor_3x3(M1)),
            ("c", P1, c),
            ("theta", P1, angle),
            ("sigma", DG0t, tensor_3x3(sigma)),
            ("Dr", DG0t, tensor_3x3(fl_end.Dr)),
            ("entropy_production", dolfinx.fem.functionspace(mesh, ("DG", 0)), end_model.entropy_production(L_end, M1)),
        ]
        if p is not None:
            spec.insert(1, ("p", P1, p))
        self.fields = []
        for name, V, e in spec:
            f = dolfinx.fem.Function(V, name=name)
            self.fields.append((f, jit.expression(e, V.element.interpolation_points, comm=mesh.comm)))
        self.region_field = self._region_field()

    def _region_field(self) -> dolfinx.fem.Function | None:
        """The cell array ``region`` of fields.xdmf: each cell's region tag (None: no named regions)."""
        if not self.domain.regions:
            return None
        f = dolfinx.fem.Function(dolfinx.fem.functionspace(self.domain.mesh, ("DG", 0)), name="region")
        for name, tag in self.domain.regions.items():
            f.x.array[self.domain.region_cells(name)] = tag
        return f

    def close(self) -> None:
        """Destroy the solver's PETSc objects (SNES, KSP, MUMPS factor, matrices, vectors, index sets)
        on every rank of the run's communicator (collective; idempotent). The run's writers are closed
        at the end of each :meth:`run`. A closed simulation cannot run again."""
        if not self.closed:
            self.problem.close()
        super().close()

    # ------------------------------------------------------------------------------------
    def load_inputs(self) -> None:
        self._shape = self.initial_shape()

    def initial_shape(self) -> SampledShape | None:
        """The initial M from [initial] (None: isotropic M0 I)."""
        ini = self.scene.initial
        if ini.M != "file":
            return None
        path = Path(ini.file)
        return shape_from_file(path if path.is_absolute() else self.base_dir / path)

    def set_initial(self) -> None:
        self.problem.set_initial(self.scene.model.M0, self._shape)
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
        """fields.xdmf (its ``region`` array's names as a note), and view.py, the ParaView script for it."""
        write_view_script(out / "view.py", self.domain.regions, self.comm)
        names = region_names(self.domain.regions)
        notes = {"region": names} if names else None
        return FieldWriter(out / "fields.xdmf", self.domain.mesh, start=start, notes=notes)

    def write_fields(self, writer: FieldWriter, t: float) -> None:
        for f, e in self.fields:
            f.interpolate(e)
        fixed = [self.region_field] if self.region_field is not None else []
        writer.write(t, [f for f, _ in self.fields] + fixed)

    def rates(self) -> dict[str, Any]:
        """Rate/stress averages of the step just solved, over the domain and each region (call before
        the mesh moves)."""
        r = self.rate_averages()
        entropy_min, where = self.entropy_minimum()
        sc = self.problem.sc
        t_eval = float(sc.t.value + sc.alpha.value * sc.dt.value)
        if msg := self.entropy_monitor.observe(t_eval, entropy_min, where, float(r["entropy_production"])):
            log.warning(msg)
        out: dict[str, Any] = {
            "grad_v": r["grad_v"],
            "sigma": r["sigma"],
            "Dr": r["Dr"],
            "entropy_production": float(r["entropy_production"]),
            "entropy_production_min": entropy_min,
        }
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
            regions.update(
                {
                    f"regions/{r}/area": float(ar["area"]),
                    f"regions/{r}/c": float(ar["c"]),
                    f"regions/{r}/theta": mean_angle(ar["elongation"]),
                    f"regions/{r}/elongation": ar["elongation"],
                }
            )
        row = state_row(
            t,
            dt,
            t_eval,
            its,
            cutbacks,
            c=float(a["c"]),
            elongation=a["elongation"],
            M=a["M"],
            step=self._rates if solved else None,
            area=float(a["area"]),
            shape=check_shape(self.problem.M_n),
        )
        row["entropy_production_min"] = rates.get("entropy_production_min", np.nan)
        row.update({k: v for k, v in rates.items() if k.startswith("regions/")})
        row.update(regions)
        return row

    def check_step(self) -> str | None:
        """Why the solved step's end state is inadmissible (NaN/Inf in M, M not SPD, an inverted
        cell), or None; judged before the step is accepted, so a failure is a cut-back."""
        pb = self.problem
        M = pb.trial_shape()
        chk = check_shape(M)
        if not chk.finite:
            x = first_nonfinite_node(M)
            return "NaN or Inf in M" + (f" at x = {format_point(x)}" if x is not None else "")
        if chk.min_eigenvalue <= 0.0:
            return (
                f"M lost positive-definiteness at x = {format_point(chk.where)} "
                f"(smallest eigenvalue {chk.min_eigenvalue:.3e})"
            )
        amin, where = pb.frame.check_orientation(pb.frame.step_displacement() if pb.frame.moves_mesh else None)
        glob = self.comm.allreduce((amin, self.comm.rank), op=MPI.MINLOC)
        if glob[0] <= 0.0:
            where = self.comm.bcast(where, root=glob[1])
            return f"a mesh cell inverted near x = {format_point(where)} (Lagrangian frame)"
        return None

    def describe(self) -> str:
        return (
            f"{self.problem.num_dofs} dofs, {self.problem.frame.name} frame, "
            f"formulation {self.problem.formulation.name}"
        )

    def log_warnings(self) -> None:
        if not self.entropy_monitor.check.unconditional:
            log.warning("entropy production: %s", self.entropy_monitor.check.describe())

    restartable = True

    def fresh_start(self) -> None:
        self.problem.fresh_start()

    def _companion_names(self) -> tuple[str, ...]:
        """The checkpoint's names of the uniform companion run's state (none without one)."""
        return tuple(f"companion/{k}" for k in self.companion.checkpoint_names) if self.companion else ()

    def save_state(self, out: Path, state: LoopState) -> None:
        extra = None
        if self.companion is not None:
            extra = {f"companion/{k}": v for k, v in self.companion.checkpoint_arrays().items()}
        write_checkpoint(out, self.problem, state, self.scene.to_dict(), self.geometry0, self.scene.path, extra)
        log.info("checkpoint at t = %.6g (step %d)", state.t, state.step)

    def load_state(self, out: Path) -> LoopState:
        st = read_checkpoint(out, self.problem, self.geometry0)
        iso = self.scene.model.M0 * np.eye(2)
        self.problem.set_inflow(iso, iso)  # as set_initial; a companion run sets it at every step
        if self.companion is not None:
            arrays, _ = read_arrays(out, self.comm, self._companion_names(), solver="fem")
            self.companion.set_initial()
            self.companion.restore_arrays({k.split("/", 1)[1]: v for k, v in arrays.items()})
        return st

    def solver_metrics(self) -> dict[str, Any]:
        """The step solver's metrics, and the Newton predictor's order and untrusted quadratic starts."""
        out = self.problem.solver.metrics_summary()
        pred = self.problem.predictor
        if pred.enabled:
            out["predictor"] = {
                "order": pred.order,
                "quadratic_not_trusted": pred.quadratic_not_trusted,
                "line_not_trusted": pred.line_not_trusted,
            }
        return out

    def record(self) -> SolverRecord:
        pb = self.problem
        return SolverRecord(
            dofs=pb.num_dofs,
            cells=self.domain.mesh.topology.index_map(2).size_global,
            frame=pb.frame.name,
            active_coefficients=list(pb.model.info["active"]),
            pressure_pinned=pb.pressure_pinned,
            constraints=pb.constraint_info,
            petsc_options=pb.petsc_options,
        )

    def integrate(self, loop: TimeLoop, observers: Sequence[Observer], first_outputs: bool) -> None:
        integrate_steps(loop, self, observers, first_outputs)
