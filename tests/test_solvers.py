"""The linear solvers of the Newton iterations: the M-first preconditioned GMRES keeps its Krylov count
within the bound on two mesh sizes, in both frames, with periodic ties and with the rigid-rotation
tie, and gives MUMPS's solution; ``solver.linear = "auto"``, ``solver.reuse_jacobian = "auto"`` and the
run's solver metrics."""

from __future__ import annotations

import itertools
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.solvers.jacobian_reuse import REUSE_MIN_DOFS, choose_reuse
from epimech.discretisation.solvers.linear_solvers import choose_linear
from epimech.discretisation.solvers.solver_metrics import PHASES
from epimech.run.fem.simulation import Simulation
from epimech.scene.schema import SCHEMA, load_scene

ROOT = Path(__file__).resolve().parents[1]

#: Krylov iterations per Newton iteration that the preconditioner must stay within (issue bound)
KRYLOV_BOUND = 20


def run(tmp_path: Path, scene: str, linear: str, nx: int, *overrides: str) -> tuple[np.ndarray, dict]:
    """The final state and the run.json info of a short run of a demo scene."""
    sc = load_scene(
        ROOT / f"demos/scenes/{scene}.toml",
        [f"geometry.nx={nx}", f"geometry.ny={nx}", f"solver.linear='{linear}'", "output.interval=0", *overrides],
    )
    with Simulation(sc) as sim:
        summary = sim.run(tmp_path / f"{scene}-{linear}-{nx}", progress=False, quiet=True)
        state = sim.problem.w.x.array.copy()
    return state, summary.info


@pytest.mark.parametrize(
    ("scene", "overrides"),
    [
        ("stretch_relaxation", ("time.t_end=0.06",)),  # Lagrangian, moving mesh, free top and bottom
        ("shear_flow", ("time.t_end=0.5",)),  # Eulerian, periodic ties in x
        # Fig. 4: traction-free, the rigid-rotation tie removes one velocity component of one node
        ("contraction_elongation", ("time.t_end=0.6",)),
    ],
)
def test_krylov_count_is_bounded_flat_in_h_and_the_solution_is_mumps(tmp_path, scene, overrides):
    per_newton = []
    for nx in (8, 16):
        direct, _ = run(tmp_path, scene, "mumps", nx, *overrides, "solver.reuse_jacobian=false")
        iterative, info = run(tmp_path, scene, "fieldsplit", nx, *overrides, "solver.reuse_jacobian=false")
        # the same Newton iterates to the Newton tolerance (snes_rtol 1e-10 on the residual)
        assert np.max(np.abs(iterative - direct)) <= 1e-7 * np.max(np.abs(direct)), nx
        metrics = info["solver_metrics"]
        assert metrics["linear"] == "fieldsplit"
        per_newton.append(metrics["linear_iterations_per_newton"])
    assert max(per_newton) <= KRYLOV_BOUND, per_newton
    assert per_newton[1] <= 1.15 * per_newton[0], per_newton  # does not grow with h


def test_metrics_count_the_direct_solves_and_split_the_time(tmp_path, monkeypatch):
    """MUMPS: one back-substitution per Newton iteration; every phase is timed and none inside another:
    with a clock that advances one tick per reading, each timed call lasts one tick, so a phase's time
    is its number of calls (a phase timed within another would count the other's ticks twice); auto
    picks MUMPS for a small run on one rank and says so."""
    ticks = itertools.count()
    clock = SimpleNamespace(perf_counter=lambda: float(next(ticks)))
    monkeypatch.setattr("epimech.discretisation.solvers.solver_metrics.time", clock)
    _, info = run(tmp_path, "stretch_relaxation", "auto", 6, "time.t_end=0.06")
    m = info["solver_metrics"]
    assert m["linear"] == "mumps" and m["linear_reason"].startswith("auto:")
    assert m["linear_iterations"] == info["newton_iterations"]
    assert m["calls"]["solve"] == info["newton_iterations"]
    assert m["calls"]["setup"] == m["calls"]["jacobian"] <= info["newton_iterations"]
    for phase in PHASES:
        assert m[f"time_{phase}"] == m["calls"][phase] > 0, phase
    assert m["peak_rss_mb"] > 10


@pytest.mark.parametrize("nx", [1, 4])
def test_reuse_auto_keeps_the_jacobian_from_the_measured_size_on_and_run_json_says_so(tmp_path, nx):
    """solver.reuse_jacobian = auto (the default) with MUMPS: a fresh factorisation at every Newton iteration below
    REUSE_MIN_DOFS (1 x 1: 46 dofs), the kept one from there on (4 x 4: 454 dofs); run.json's solver
    metrics report the choice that was applied, and why."""
    _, info = run(tmp_path, "stretch_relaxation", "mumps", nx, "time.t_end=0.1", "solver.reuse_jacobian='auto'")
    m, newton = info["solver_metrics"], info["newton_iterations"]
    keep = info["dofs"] >= REUSE_MIN_DOFS
    assert keep == (nx == 4)
    assert m["reuse_jacobian"] is keep
    assert m["reuse_jacobian_reason"] == choose_reuse("auto", info["dofs"], "mumps")[1]
    assert m["reuse_jacobian_reason"].startswith(f"auto: {info['dofs']} dofs")
    if keep:
        assert m["calls"]["setup"] < newton / 2
    else:
        assert m["calls"]["setup"] == newton


def test_reuse_auto_is_off_below_the_measured_size_with_a_direct_solver_only():
    """choose_reuse: auto is off below REUSE_MIN_DOFS and on from it with the direct solvers, on at
    every size with the Krylov ones (only their preconditioner is kept); true / false are kept."""
    small, large = REUSE_MIN_DOFS - 1, 10**6
    for linear in ("mumps", "condensed_mumps"):
        assert choose_reuse("auto", small, linear)[0] is False
        assert choose_reuse("auto", REUSE_MIN_DOFS, linear)[0] is True
        assert choose_reuse("auto", large, linear)[0] is True
    for linear in ("fieldsplit", "condensed"):
        assert choose_reuse("auto", small, linear)[0] is True
    assert choose_reuse(False, large, "mumps") == (False, "solver.reuse_jacobian")
    assert choose_reuse(True, small, "mumps") == (True, "solver.reuse_jacobian")
    why = choose_reuse("auto", small, "mumps")[1]
    assert f"{small} dofs < {REUSE_MIN_DOFS}" in why and "benchmarks/jacobian_reuse.py" in why
    assert f"from {REUSE_MIN_DOFS} dofs on" in SCHEMA["solver"]["reuse_jacobian"].doc  # docs/scene.md


def test_a_preconditioner_over_the_bound_is_strengthened_and_then_within_it(tmp_path):
    """eta / eta1 = 0.1 on 24 x 24: the M-first PC with one prolongation smoothing in its velocity AMG
    (the default) takes more Krylov iterations than the bound in some solves; with
    ``solver.strengthen_above = 20`` it is strengthened (two smoothings) after the first such solve and
    the run then stays within the bound on average, with MUMPS's solution; smoothings that the PETSc
    options choose are kept."""
    base = ("model.eta=0.1", "time.t_end=0.1")
    strengthen = "solver.strengthen_above=20"
    direct, _ = run(tmp_path / "direct", "stretch_relaxation", "mumps", 24, *base)
    strong, info = run(tmp_path / "strong", "stretch_relaxation", "fieldsplit", 24, *base, strengthen)
    _, info_plain = run(tmp_path / "plain", "stretch_relaxation", "fieldsplit", 24, *base)
    chosen = "solver.petsc_options={m_first_v_pc_gamg_agg_nsmooths=1}"
    _, info_chosen = run(tmp_path / "chosen", "stretch_relaxation", "fieldsplit", 24, *base, strengthen, chosen)
    m, m_plain = info["solver_metrics"], info_plain["solver_metrics"]
    assert m["amg_prolongation_smooths"] == 2 and m_plain["amg_prolongation_smooths"] == 1
    assert info_chosen["solver_metrics"]["amg_prolongation_smooths"] == 1
    assert m["linear_iterations_per_newton"] <= KRYLOV_BOUND
    assert m_plain["linear_iterations_per_newton"] > m["linear_iterations_per_newton"] + 3
    assert np.max(np.abs(strong - direct)) <= 1e-7 * np.max(np.abs(direct))


def test_eisenstat_walker_is_honoured_and_converges_to_the_same_tolerance(tmp_path):
    """``snes_ksp_ew`` loosens the Krylov tolerance of the early Newton iterations (PETSc sets it in the
    KSP's pre-solve hook, which the solve timing must then leave alone): fewer Krylov iterations per
    Newton iteration, the same converged state; the solves are reported as not timed."""
    base = ("time.t_end=0.04", "solver.reuse_jacobian=false")
    exact, info = run(tmp_path / "exact", "stretch_relaxation", "fieldsplit", 8, *base)
    ew, info_ew = run(
        tmp_path / "ew", "stretch_relaxation", "fieldsplit", 8, *base, "solver.petsc_options={snes_ksp_ew=true}"
    )
    assert np.max(np.abs(ew - exact)) <= 1e-7 * np.max(np.abs(exact))
    m, m_ew = info["solver_metrics"], info_ew["solver_metrics"]
    assert m_ew["linear_iterations_per_newton"] < 0.7 * m["linear_iterations_per_newton"]
    assert m_ew["time_solve"] is None and m["time_solve"] > 0
    assert "solves not timed" in m_ew["description"]


def test_auto_is_mumps_where_it_was_measured_faster_and_says_why():
    """auto takes MUMPS at every size and rank count (no crossover was measured); run.json's reason
    names the size, the ranks and the measurement; an explicit choice is kept."""
    assert choose_linear("fieldsplit", 10**3, 1) == ("fieldsplit", "solver.linear")
    for dofs, ranks in ((10**3, 1), (963_206, 2), (10**8, 64)):
        choice, why = choose_linear("auto", dofs, ranks)
        assert choice == "mumps" and f"{dofs} dofs on {ranks} rank(s)" in why and "docs/performance.md" in why


def test_the_padded_velocity_block_is_the_reduced_one_plus_a_decoupled_dummy():
    """Node 1 lost its y component (a rotation tie): the padded block has S on the kept rows and
    columns, and the dummy row and column hold only the mean diagonal of S."""
    from epimech.discretisation.solvers.linear_solvers import velocity_padding

    from mpi4py import MPI
    from petsc4py import PETSc

    keep = np.array([True, True, True, False, True, True])
    pad = velocity_padding(keep, np.ones(6, dtype=bool), MPI.COMM_SELF)
    dense = np.random.default_rng(3).normal(size=(5, 5)) + 5 * np.eye(5)
    S = PETSc.Mat().createDense((5, 5), array=dense.copy(), comm=MPI.COMM_SELF).convert("aij")
    padded = pad.pad(S)
    assert padded.getBlockSize() == 2
    out = padded.convert("dense").getDenseArray()
    assert np.array_equal(out[np.ix_(keep, keep)], dense)
    assert out[3, 3] == pytest.approx(np.trace(dense) / 5)
    assert not np.any(np.delete(out[3], 3)) and not np.any(np.delete(out[:, 3], 3))


@pytest.mark.parametrize(
    ("scene", "overrides"),
    [
        # Lagrangian, through the loading breakpoint at t = ln 5 (the stretch stops: a poor extrapolation)
        ("stretch_relaxation", ("time.t_end=1.8",)),
        ("shear_flow", ("time.t_end=3.0",)),  # Eulerian, periodic ties: Newton on the reduced unknowns
    ],
)
def test_the_predictor_saves_newton_iterations_to_the_same_tolerance(tmp_path, scene, overrides):
    """Newton from the extrapolated state converges to the state Newton from w_n converges to (to the
    Newton tolerance: the same tolerance, relative to the residual at w_n), in fewer iterations."""
    plain, info_plain = run(tmp_path / "plain", scene, "mumps", 8, *overrides, "solver.predictor=false")
    predicted, info = run(tmp_path / "predicted", scene, "mumps", 8, *overrides, "solver.predictor=true")
    assert info["steps"] == info_plain["steps"]
    assert np.max(np.abs(predicted - plain)) <= 1e-8 * np.max(np.abs(plain))
    assert info["newton_iterations"] < info_plain["newton_iterations"]
    assert info["solver_metrics"]["predictor"]["order"] == 2 and "predictor" not in info_plain["solver_metrics"]


def test_newton_takes_an_iteration_from_a_prediction_that_meets_the_tolerance(tmp_path):
    """The log-formulation stretch at lambda dt = 1 (a = 20, rate 10, dt 0.1): the line through two
    states extrapolates c to 4.0 where the step's solution is 3.4, with a residual already below
    the tolerance. Newton must still iterate from it: the predicted run equals the one from w_n."""
    from runs import read_series, run_raw, stretch_scene

    series = {}
    for predictor in (False, True):
        raw = stretch_scene(nx=1, dt=0.1, t_end=0.6, rate=10.0, ratio=20.0, formulation="log")
        raw["solver"] = {"predictor": predictor}
        run_raw(raw, tmp_path / str(predictor))
        series[predictor] = read_series(tmp_path / str(predictor))
    assert len(series[True]["t"]) == len(series[False]["t"])
    assert np.max(np.abs(series[True]["c"] - series[False]["c"])) < 1e-6
    assert np.all(series[True]["newton_iterations"][1:] >= 1)


@pytest.mark.parametrize("order", [1, 2])
def test_the_predictor_is_exact_for_polynomials_of_its_order_on_uneven_steps(order):
    """w(t) a polynomial of degree ``order`` (a different one per entry), steps of 0.3, 0.1, 0.25:
    the extrapolation to t_n + 0.4 is exact; one degree more is not; the first step only primes."""
    from epimech.discretisation.solvers.predictor import Predictor

    rng = np.random.default_rng(7)
    coefficients = rng.normal(size=(order + 2, 5))

    def w(t: float, degree: int) -> np.ndarray:
        return sum(coefficients[k] * t**k for k in range(degree + 1))

    for degree, exact in ((order, True), (order + 1, False)):
        pred, t = Predictor(True, order, trust=np.inf), 0.0  # the formula alone, not its trust test
        for dt in (0.3, 0.1, 0.25):
            assert (pred.guess(w(t, degree), dt) is None) == (t < 0.35)  # priming, then no history yet
            pred.record(w(t, degree), dt)
            t += dt
        guess = pred.guess(w(t, degree), 0.4)
        assert (np.max(np.abs(guess - w(t + 0.4, degree))) < 1e-12) == exact
    pred.forget()
    assert pred.guess(w(t, order), 0.4) is None


@pytest.mark.parametrize(("lam_dt", "start"), [(0.05, "quadratic"), (0.5, None)])
def test_an_extrapolation_is_trusted_only_where_the_history_resolves_the_motion(lam_dt, start):
    """w(t) = exp(-lam t) on equal steps: the quadratic's correction to the line is (e^(lam dt) - 1)
    times the line's increment, and the line's increment is (e^(lam dt) - 1) times w_n. At lam dt = 0.05
    the quadratic is taken (and is the closer start); at lam dt = 0.5 (above the trust 0.25) the state
    changes by 65 % in a step and Newton starts from w_n (the line led Newton to another root of a
    large step's equations, test_newton_takes_an_iteration_from_a_prediction_that_meets_the_tolerance)."""
    from epimech.discretisation.solvers.predictor import QUADRATIC_TRUST, Predictor

    assert 0.05 < QUADRATIC_TRUST < np.expm1(0.5)
    dt, w = 0.1, lambda t: np.exp(-lam_dt / 0.1 * t) * np.ones(3)
    pred = Predictor(True, 2)
    for n in range(4):
        pred.record(w(n * dt), dt)
    guess, line = pred.guess(w(4 * dt), dt), w(4 * dt) + (w(4 * dt) - w(3 * dt))
    if start == "quadratic":
        assert pred.quadratic_not_trusted == pred.line_not_trusted == 0
        assert guess is not None and np.max(np.abs(guess - w(5 * dt))) < 0.1 * np.max(np.abs(line - w(5 * dt)))
    else:
        assert guess is None and pred.line_not_trusted == 1


class FakeSNES:
    """The two things the reuse policy reads of a SNES: the iteration number and the residual norm."""

    def __init__(self) -> None:
        self.it, self.norm = 0, 1.0

    def getIterationNumber(self) -> int:  # noqa: N802 (petsc4py's name)
        return self.it

    def getFunctionNorm(self) -> float:  # noqa: N802
        return self.norm


def test_a_slowly_converging_kept_jacobian_is_refreshed_at_the_next_step_not_at_once():
    """MUMPS reuse policy: a kept Jacobian that contracts by less than ``rate`` late in a step (the
    residual already down 100x) serves to the end of the step and is refreshed at the next step's
    first iteration; early in a step, or contracting by less than 2x, it is refreshed at once."""
    from epimech.discretisation.solvers.jacobian_reuse import JacobianReuse

    assembled: list[tuple[int, float]] = []
    snes = FakeSNES()
    policy = JacobianReuse(lambda s, x, J, P: assembled.append((s.it, s.norm)), rate=0.1)

    def solve(norms: list[float]) -> list[tuple[int, float]]:
        assembled.clear()
        for it, norm in enumerate(norms):
            snes.it, snes.norm = it, norm
            policy(snes, None, None, None)  # type: ignore[arg-type]
        return list(assembled)

    assert solve([1.0, 1e-2, 1e-4]) == [(0, 1.0)]  # the first solve assembles; then kept
    assert solve([1.0, 1e-2, 3e-3, 1e-3]) == []  # slow (0.3) after 100x: kept to the end of the step
    assert solve([1.0, 1e-2]) == [(0, 1.0)]  # ... and refreshed at the next step's start
    assert solve([1.0, 0.3]) == [(1, 0.3)]  # slow before 100x: at once
    assert solve([1.0, 1e-2, 1e-3, 7e-4]) == [(3, 7e-4)]  # less than 2x late in a step: at once
    policy.step_coefficients("another dt")
    assert solve([1.0]) == [(0, 1.0)]  # new scheme coefficients: at once
