"""Shared pieces of the benchmarks: machine state, result files, the Stokes floor, timed runs.

Every benchmark writes benchmarks/results/<name>.json (numbers, the machine's load average
before and after, versions, the command) and <name>.png. Ratios are measured within one run on
one machine; absolute times depend on the load (recorded).
"""

from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import dolfinx_solver  # noqa: E402  (before dolfinx)

import basix.ufl  # noqa: E402
import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT))


def machine() -> dict[str, Any]:
    """Where and under what load this ran (load average over 1, 5, 15 min; CPUs)."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "host": socket.gethostname(),
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "ranks": MPI.COMM_WORLD.size,
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "commit": commit,
        "python": platform.python_version(),
        "dolfinx": dolfinx.__version__,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }


def write_result(name: str, data: Mapping[str, Any], started: Mapping[str, Any]) -> Path:
    """benchmarks/results/<name>.json with the machine state at start and at the end (rank 0)."""
    out = RESULTS / f"{name}.json"
    if MPI.COMM_WORLD.rank == 0:
        RESULTS.mkdir(parents=True, exist_ok=True)
        doc = {
            "benchmark": name,
            "command": " ".join(sys.argv),
            "machine_start": dict(started),
            "load_average_end": list(os.getloadavg()),
            **data,
        }
        out.write_text(json.dumps(_plain(doc), indent=1) + "\n")
        print(f"wrote {out}")
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return x


def figure_path(name: str) -> Path:
    return RESULTS / f"{name}.png"


def pyplot():
    """matplotlib.pyplot with a file backend on rank 0, None on the other ranks."""
    if MPI.COMM_WORLD.rank != 0:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, name: str) -> None:
    fig.tight_layout()
    fig.savefig(figure_path(name), dpi=110)


def fit_exponent(x: list[float], y: list[float]) -> float:
    """Slope of log y against log x (least squares)."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def log(msg: str) -> None:
    if MPI.COMM_WORLD.rank == 0:
        print(msg, flush=True)


# --- the floor: one linear Taylor-Hood Stokes solve ------------------------------------------


def stokes_fieldsplit_options() -> dict[str, object]:
    """The step's iterative options (``linear_solvers.FIELDSPLIT_OPTIONS``) for a v | p Schur
    fieldsplit of Stokes: the same Krylov method and velocity AMG, Jacobi on the pressure mass."""
    from epimech.discretisation.solvers.linear_solvers import FIELDSPLIT_OPTIONS

    out: dict[str, object] = {k: v for k, v in FIELDSPLIT_OPTIONS.items() if k.startswith("ksp_")}
    out.update(
        {
            "pc_type": "fieldsplit",
            "pc_fieldsplit_type": "schur",
            "pc_fieldsplit_schur_fact_type": "upper",
            "pc_fieldsplit_schur_precondition": "a11",
            "fieldsplit_p_ksp_type": "preonly",
            "fieldsplit_p_pc_type": "jacobi",
        }
    )
    out.update(
        {
            k.replace("m_first_v_", "fieldsplit_v_"): v
            for k, v in FIELDSPLIT_OPTIONS.items()
            if k.startswith("m_first_v_") and not k.endswith("reuse_interpolation")
        }
    )
    return out


@dataclass
class _Stokes:
    """The compiled forms of :func:`stokes_solve` and its matrices (``P``: the fieldsplit preconditioner)."""

    W: Any
    Vv: Any
    a: Any
    L: Any
    bc: Any
    A: Any
    b: Any
    p_form: Any = None
    P: Any = None


def _stokes_system(nx: int, fieldsplit: bool, comm: MPI.Comm, eta: float = 5.0) -> _Stokes:
    """P2-P1 Stokes, eta D(v), v = 0 on left/right/bottom, a body force, on the scenes' unit square."""
    from geometry import rectangle

    dom = rectangle(comm, 1.0, 1.0, nx, nx, "crossed")
    mesh = dom.mesh
    cell = mesh.basix_cell()
    W = dolfinx.fem.functionspace(
        mesh,
        basix.ufl.mixed_element(
            [basix.ufl.element("Lagrange", cell, 2, shape=(2,)), basix.ufl.element("Lagrange", cell, 1)]
        ),
    )
    (v, p), (w, q) = ufl.TrialFunctions(W), ufl.TestFunctions(W)
    x = ufl.SpatialCoordinate(mesh)
    viscous = eta * ufl.inner(ufl.sym(ufl.grad(v)), ufl.sym(ufl.grad(w)))
    a = dolfinx.fem.form((viscous - p * ufl.div(w) - q * ufl.div(v)) * ufl.dx)
    f = ufl.as_vector([ufl.sin(3 * x[1]), ufl.cos(2 * x[0])])
    L = dolfinx.fem.form(ufl.inner(f, w) * ufl.dx)
    Vv, _ = W.sub(0).collapse()
    facets = np.concatenate([dom.boundary_facets(n) for n in ("left", "right", "bottom")])
    dofs = dolfinx.fem.locate_dofs_topological((W.sub(0), Vv), mesh.topology.dim - 1, facets)
    bc = dolfinx.fem.dirichletbc(dolfinx.fem.Function(Vv), dofs, W.sub(0))
    system = _Stokes(W, Vv, a, L, bc, dolfinx.fem.petsc.create_matrix(a), dolfinx.fem.petsc.create_vector(W))
    if fieldsplit:
        system.p_form = dolfinx.fem.form((viscous - (1.0 / eta) * p * q) * ufl.dx)
        system.P = dolfinx.fem.petsc.create_matrix(system.p_form)
    return system


def _stokes_ksp(s: _Stokes, linear: str, comm: MPI.Comm) -> PETSc.KSP:
    """The KSP with the project's MUMPS or Schur-fieldsplit options (and the v/p index sets)."""
    from epimech.discretisation.solvers.linear_solvers import MUMPS_OPTIONS, rigid_modes

    ksp = PETSc.KSP().create(comm)
    prefix = f"stokes_{linear}_"
    ksp.setOptionsPrefix(prefix)
    opts = PETSc.Options()
    for k, val in (MUMPS_OPTIONS if linear == "mumps" else stokes_fieldsplit_options()).items():
        opts[f"{prefix}{k}"] = val
    ksp.setOperators(s.A, s.P if s.P is not None else s.A)
    ksp.setFromOptions()
    if linear == "fieldsplit":
        _, v_dofs = s.W.sub(0).collapse()
        v_dofs = np.asarray(v_dofs, dtype=np.int32).ravel()
        im = s.W.dofmap.index_map
        owned = v_dofs < im.size_local
        is_v = PETSc.IS().createGeneral(im.local_to_global(v_dofs[owned]).astype(PETSc.IntType), comm=comm)
        is_v.setBlockSize(2)
        rest = np.setdiff1d(np.arange(im.size_local, dtype=np.int32), v_dofs)
        is_p = PETSc.IS().createGeneral(im.local_to_global(rest).astype(PETSc.IntType), comm=comm)
        node = np.arange(len(v_dofs)) // 2
        xy = s.Vv.tabulate_dof_coordinates()[node[owned], :2]
        is_v.compose("nearnullspace", rigid_modes(xy, (np.arange(len(v_dofs)) % 2)[owned], comm))
        ksp.getPC().setFieldSplitIS(("v", is_v), ("p", is_p))
    return ksp


def _assemble(matrix: PETSc.Mat, form: Any, bc: Any) -> None:
    matrix.zeroEntries()
    dolfinx.fem.petsc.assemble_matrix(matrix, form, bcs=[bc])
    matrix.assemble()


def _assemble_and_solve(s: _Stokes, ksp: PETSc.KSP, uh: dolfinx.fem.Function) -> None:
    _assemble(s.A, s.a, s.bc)
    if s.P is not None:
        _assemble(s.P, s.p_form, s.bc)
    with s.b.localForm() as bl:
        bl.set(0.0)
    dolfinx.fem.petsc.assemble_vector(s.b, s.L)
    dolfinx.fem.petsc.apply_lifting(s.b, [s.a], bcs=[[s.bc]])
    s.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(s.b, [s.bc])
    ksp.solve(s.b, uh.x.petsc_vec)
    uh.x.scatter_forward()


def stokes_solve(nx: int, linear: str = "mumps", repeats: int = 3, comm: MPI.Comm = MPI.COMM_WORLD) -> dict[str, Any]:
    """Time one P2-P1 Stokes solve (assemble A and b, factorise or set up the preconditioner, solve)
    on the scenes' mesh (unit square, nx x nx crossed), eta D(v), v given on three sides, a body force.

    ``first`` includes the symbolic analysis; ``repeat`` (median of the following solves, each
    re-assembling and re-factorising) is the floor a time step is compared with.
    """
    system = _stokes_system(nx, linear == "fieldsplit", comm)
    ksp = _stokes_ksp(system, linear, comm)
    uh = dolfinx.fem.Function(system.W)
    times, its = [], []
    for _ in range(repeats + 1):
        comm.Barrier()
        t0 = time.perf_counter()
        _assemble_and_solve(system, ksp, uh)
        comm.Barrier()
        times.append(time.perf_counter() - t0)
        its.append(ksp.getIterationNumber())
    index_map = system.W.dofmap.index_map
    return {
        "nx": nx,
        "linear": linear,
        "dofs": index_map.size_global * system.W.dofmap.index_map_bs,
        "first": times[0],
        "repeat": float(np.median(times[1:])),
        "krylov_iterations": its[-1],
        "ksp_reason": ksp.getConvergedReason(),
    }


# --- a timed run of a scene -------------------------------------------------------------------


def timed_run(
    overrides: list[str],
    out: Path,
    scene: str = "demos/scenes/stretch_relaxation.toml",
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> dict[str, Any]:
    """Run a scene (no outputs but run.json) and return run.json's numbers."""
    from epimech.run.fem.simulation import Simulation
    from epimech.scene.schema import load_scene

    sc = load_scene(ROOT / scene, ["output.interval=0", "output.series=false", *overrides])
    sim = Simulation(sc, comm)
    summary = sim.run(out, force=True, progress=False)
    return summary.info


def worker_result(script: str, args: list[str], out: Path, ranks: int = 1) -> dict[str, Any]:
    """Run ``script --worker *args`` in its own ``mpiexec -n ranks`` process (OMP_NUM_THREADS=1) and
    return the ``out``/result.json it wrote, with the 1-minute load average before it started."""
    mpiexec = str(Path(sys.executable).with_name("mpiexec"))
    load = os.getloadavg()[0]
    subprocess.run(
        [mpiexec, "-n", str(ranks), sys.executable, script, "--worker", *args],
        check=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    result = json.loads((out / "result.json").read_text())
    result["load_average_before"] = load
    return result


def measure_in_process(script: str, nx: int, label: str, steps: int, tmp: Path) -> dict[str, Any]:
    """``script --worker nx label steps DIR`` in its own process (:func:`worker_result`), in a fresh
    directory under ``tmp``; its result with ``nx`` and ``label``."""
    out = tmp / f"{label}-{nx}-{len(list(tmp.iterdir()))}"
    out.mkdir(parents=True)
    result = worker_result(script, [str(nx), label, str(steps), str(out)], out)
    result.update(nx=nx, label=label)
    return result


def plot_solver_panels(
    curves: list[tuple[str, list, list[dict]]], xlabel: str, name: str, stokes: bool = False
) -> None:
    """Time per step, Krylov iterations per Newton iteration and peak RSS per dof (run.json's
    solver metrics) of each (label, x, rows) curve, in three panels; ``stokes``: also each row's
    one-Stokes-solve time."""
    plt = pyplot()
    if plt is None:
        return
    fig, ax = plt.subplots(1, 3, figsize=(14.5, 4.3))
    for label, x, rows in curves:
        ax[0].loglog(x, [r["time_per_step_after_first"] for r in rows], "o-", label=f"{label}: step")
        if stokes:
            ax[0].loglog(x, [r["stokes_repeat"] for r in rows], "x:", label=f"{label}: one Stokes solve")
        ax[1].semilogx(x, [r["linear_iterations_per_newton"] for r in rows], "o-", label=label)
        ax[2].semilogx(x, [r["memory_per_dof_kb"] for r in rows], "o-", label=label)
    ax[0].set(xlabel=xlabel, ylabel="s", title="time per step (stretch scene, 1 rank)")
    ax[1].axhline(20, color="k", lw=0.8, ls="--")
    ax[1].set(xlabel=xlabel, ylabel="Krylov its / Newton it", title="linear iterations per Newton iteration")
    ax[2].set(xlabel=xlabel, ylabel="kB per dof", title="peak RSS per dof")
    for a in ax:
        a.legend(fontsize=7)
    save_figure(fig, name)
