"""`epimech fit`: parameters from measured curves, their uncertainties and identifiability.

The synthetic data of c alone come from an independent reference, the reduced stretch equation
Eq. 18 integrated by scipy (:func:`epimech.analysis.closed_forms.stretch_c`), not from the fitted
path (the scene run by the uniform solver through UFL), plus seeded Gaussian noise; those with a
stress (no closed form) from the scene at known parameters, and the tests check invariants of the
fit (a minimum, the weights' fixed point, the rank) rather than values.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

from epimech.analysis.closed_forms import stretch_c
from epimech.cli import main
from epimech.experiments import fit as fit_module
from epimech.experiments.fit import (
    WEIGHT_RTOL,
    EvaluationError,
    Residuals,
    RunEvaluator,
    data_stops,
    fit_parameters,
    uncertainty,
)
from epimech.experiments.fit_file import (
    BoundsError,
    FitDataError,
    FitFileError,
    TimeRangeError,
    UnknownKeyError,
    load_fit,
)
from epimech.experiments.fit_report import run_fit
from epimech.experiments.identifiability import THRESHOLD, profile
from epimech.experiments.observables import UnknownObservableError

from mpi4py import MPI

#: The scene's coefficients (Gamma(0) = 0.5, tau_r = eta1) and loading, in the reduced units.
TRUE = {"M0": 1.0 / math.pi, "gamma0": 0.1128379167095513, "kappa0": 0.0636619772367581, "eta1": 1.0, "nu1": 0.1}
RATE, RATIO = 1.0, 2.0

SCENE = """
[model]
M0 = 0.3183098861837907
gamma0 = 0.1128379167095513
kappa0 = 0.0636619772367581
eta1 = 1.0
nu1 = 0.1
[loading]
type = "stretch"
rate = {rate}
ratio = {ratio}
[time]
t_end = {t_end}
dt = {dt}
[solver]
kind = "{kind}"
[geometry]
nx = 2
ny = 2
"""


def write_case(
    d: Path,
    t: np.ndarray,
    columns: dict[str, np.ndarray],
    parameters: str,
    *,
    observables: str = '["c"]',
    t_end: float = 3.0,
    dt: float = 0.05,
    kind: str = "uniform",
    extra: str = "",
) -> Path:
    """scene.toml, data.csv and fit.toml in ``d``; the fit file's path."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "scene.toml").write_text(SCENE.format(rate=RATE, ratio=RATIO, t_end=t_end, dt=dt, kind=kind))
    header = ",".join(["t", *columns])
    rows = [",".join(repr(float(v)) for v in (ti, *(c[i] for c in columns.values()))) for i, ti in enumerate(t)]
    (d / "data.csv").write_text("\n".join([header, *rows]) + "\n")
    text = f'[fit]\nscene = "scene.toml"\ndata = "data.csv"\nobservables = {observables}\n{extra}\n'
    (d / "fit.toml").write_text(text + "[fit.parameters]\n" + parameters)
    return d / "fit.toml"


def noisy_c(t: np.ndarray, sigma: float, seed: int, **changes: float) -> np.ndarray:
    c = stretch_c(t, {**TRUE, **changes}, RATE, RATIO)
    return c + np.random.default_rng(seed).normal(0.0, sigma, len(t))


ETA1_NU1 = """
"model.eta1" = { initial = 2.0, min = 0.1, max = 10.0 }
"model.nu1" = { initial = 0.3, min = -0.5, max = 0.9 }
"""


def test_batched_evaluations_equal_one_run_each(tmp_path):
    """The fit's finite-difference columns of a uniform scene run as one in-memory batch; each equals
    the run of its own (the generic loop with an observer at the data times) to 1e-10, and both match
    the independent Eq. 18 reference to the time discretisation's error."""
    t = np.linspace(0.0, 3.0, 13)
    spec = load_fit(write_case(tmp_path, t, {"c": noisy_c(t, 0.01, seed=2)}, ETA1_NU1))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        X = [np.array([1.0, 0.1]), np.array([1.3, 0.1]), np.array([1.0, 0.4])]
        batched = ev.many(X)
        one_each = [ev._observables(ev.observe(tuple(x))) for x in X]
    finally:
        ev.close()
    assert ev.evaluations == 3
    for b, o in zip(batched, one_each, strict=True):
        np.testing.assert_allclose(b, o, rtol=0, atol=1e-10)
    assert np.max(np.abs(batched[0][:, 0] - stretch_c(t, TRUE, RATE, RATIO))) < 1e-3


def test_a_fit_reads_its_scene_file_once(tmp_path):
    """Every evaluation starts from the scene table read with the fit file: a scene file edited (here:
    broken) during a fit changes nothing (under mpiexec, rank 0 reads it for every rank)."""
    t = np.linspace(0.0, 1.0, 6)
    spec = load_fit(write_case(tmp_path, t, {"c": noisy_c(t, 0.01, seed=4)}, ETA1_NU1, t_end=1.0))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        before = ev(np.array([1.0, 0.1]))
        (tmp_path / "scene.toml").write_text("[model\n")
        after = RunEvaluator(spec, MPI.COMM_SELF)
        np.testing.assert_array_equal(after(np.array([1.0, 0.1])), before)
        after.close()
    finally:
        ev.close()


@pytest.mark.parametrize("given_sigma", [True, False])
def test_parameters_recovered_within_three_standard_errors(tmp_path, given_sigma):
    t = np.linspace(0.0, 3.0, 31)
    sigma = 0.01
    cols = {"c": noisy_c(t, sigma, seed=3)}
    if given_sigma:
        cols["sigma_c"] = np.full_like(t, sigma)
    spec = load_fit(write_case(tmp_path, t, cols, ETA1_NU1))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        res = fit_parameters(spec, ev)
    finally:
        ev.close()
    assert res.status == "converged"
    for k, key in enumerate(("eta1", "nu1")):
        assert abs(res.x[k] - TRUE[key]) < 3.0 * res.standard_errors[k], (key, res.x[k], res.standard_errors[k])
    # the standard errors mean something: eta1 is known to ~1 %, not to 1e-6 or 100 %
    assert 1e-3 < res.standard_errors[0] < 0.05
    if not given_sigma:  # estimated from the residuals: close to the noise that was added
        assert res.weights.source == ["estimated"]
        assert res.weights.sigma[0, 0] == pytest.approx(sigma, rel=0.35)
    assert abs(res.correlation[0, 1]) < 1.0 and res.correlation[0, 0] == pytest.approx(1.0)


def test_run_is_evaluated_at_the_data_times_not_interpolated(tmp_path):
    """Data times between the scene's steps (dt = 0.3) are hit exactly: the evaluated c at the
    stop of the stretch (a kink) and at irregular times equals the reference to the scheme's accuracy."""
    t_stop = math.log(RATIO) / RATE
    t = np.array([0.0, 0.13, 0.41, t_stop, 0.97, 1.51, 2.2])
    exact = stretch_c(t, TRUE, RATE, RATIO)
    spec = load_fit(
        write_case(tmp_path, t, {"c": exact}, '"model.eta1" = { initial = 1.0, min = 0.1, max = 10.0 }', dt=0.01)
    )
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        m = ev([1.0])[:, 0]
    finally:
        ev.close()
    assert np.allclose(m, exact, atol=2e-5)  # midpoint at dt <= 0.01; linear interpolation would be off by ~1e-3


def test_gamma0_and_eta1_are_not_identifiable_separately(tmp_path):
    """Stretch-relaxation at small c depends on tau_r = eta1 / (2 Gamma(0)) only. gamma0's profile
    is flat (eta1, with wide bounds, keeps tau_r); eta1's rises only where gamma0 reaches a bound."""
    t = np.linspace(0.0, 3.0, 16)
    params = """
"model.gamma0" = { initial = 0.2, min = 0.05, max = 0.5 }
"model.eta1" = { initial = 1.2, min = 0.2, max = 8.0 }
"""
    spec = load_fit(write_case(tmp_path / "pair", t, {"c": noisy_c(t, 0.01, seed=5)}, params, dt=0.1))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        res = fit_parameters(spec, ev)
        prof = [profile(spec, ev, res, k) for k in range(2)]
    finally:
        ev.close()
    assert [p.identifiable for p in prof] == [False, False]
    assert np.max(prof[0].delta_chi2) < THRESHOLD and prof[0].verdict == "not identifiable: flat profile"
    assert prof[1].interval == (None, None) and prof[1].pinned[np.argmax(prof[1].delta_chi2)]
    assert "another parameter is at a bound" in prof[1].verdict
    assert prof[0].values.min() == 0.05 and prof[0].values.max() == 0.5  # followed to both bounds
    # what is identified is their combination tau_r = eta1 / (2 Gamma(0))
    g0 = res.x[0] / (2.0 * math.sqrt(TRUE["M0"])) + 2.0 * math.pi * TRUE["kappa0"]
    assert res.x[1] / (2.0 * g0) == pytest.approx(1.0, rel=0.05)
    # and eta1 alone, with gamma0 known, is identifiable with a closed 95 % interval around 1
    spec1 = load_fit(write_case(tmp_path / "one", t, {"c": noisy_c(t, 0.01, seed=5)}, params.splitlines()[2], dt=0.1))
    ev1 = RunEvaluator(spec1, MPI.COMM_SELF)
    try:
        p1 = profile(spec1, ev1, fit_parameters(spec1, ev1), 0)
    finally:
        ev1.close()
    assert p1.identifiable and p1.interval[0] is not None and p1.interval[1] is not None
    assert p1.interval[0] < 1.0 < p1.interval[1] and p1.interval[1] - p1.interval[0] < 0.2


def test_fit_command_writes_its_outputs(tmp_path):
    t = np.linspace(0.0, 3.0, 16)
    path = write_case(
        tmp_path,
        t,
        {"c": noisy_c(t, 0.01, seed=7)},
        '"model.eta1" = { initial = 2.0, min = 0.1, max = 10.0 }',
        dt=0.1,
        kind="fem",
        extra='set = ["solver.kind=\\"uniform\\""]',  # the example: a 2D scene fitted on the uniform path
    )
    out = tmp_path / "out"
    assert main(["fit", str(path), "--out", str(out)]) == 0
    fit = json.loads((out / "fit.json").read_text())
    for key in ("status", "parameters", "standard_errors", "correlation", "cost", "evaluations", "message"):
        assert key in fit
    assert fit["status"] == "converged" and fit["identifiable"] == {"model.eta1": True}
    assert abs(fit["parameters"]["model.eta1"] - 1.0) < 3 * fit["standard_errors"]["model.eta1"]
    assert fit["correlation"] == [[1.0]]
    for name in ("fit.png", "profiles.png", "fit.csv", "run/series.h5"):
        assert (out / name).is_file(), name
    assert json.loads((out / "run" / "run.json").read_text())["solver"] == "uniform"
    lines = (out / "fit.csv").read_text().splitlines()
    assert lines[0] == "t,c_data,c_sigma,c_model,c_residual" and len(lines) == 17
    assert main(["fit", str(path), "--out", str(out)]) == 2  # existing output is kept
    assert json.loads((out / "fit.json").read_text()) == fit


@pytest.mark.mpi
def test_fem_path_gives_the_uniform_paths_values(tmp_path):
    """The 2D path (solver.kind = 'fem', all ranks) and the uniform path evaluate the same curve."""
    t = np.array([0.1, 0.25, 0.5, 0.9])
    values = {}
    for kind in ("uniform", "fem"):
        spec = load_fit(
            write_case(
                tmp_path / kind,
                t,
                {"c": t, "sigma_xx": t},
                '"model.eta1" = { initial = 1.0, min = 0.1, max = 10.0 }',
                observables='["c", "sigma_xx"]',
                t_end=1.0,
                dt=0.05,
                kind=kind,
            )
        )
        ev = RunEvaluator(spec, MPI.COMM_WORLD)
        try:
            values[kind] = ev([1.3])
        finally:
            ev.close()
    assert np.allclose(values["fem"], values["uniform"], rtol=1e-6, atol=1e-8)


@pytest.mark.mpi
def test_fit_through_the_2d_path_on_all_ranks(shared_tmp):
    """`epimech fit` of a 2D scene: every evaluation runs on all ranks; eta1 recovered within 3 SE."""
    t = np.linspace(0.1, 1.2, 12)
    sigma = np.full_like(t, 0.01)
    cols = {"c": noisy_c(t, 0.01, seed=11), "sigma_c": sigma}
    path = shared_tmp / "case" / "fit.toml"
    if MPI.COMM_WORLD.rank == 0:  # one writer: a rank rewriting the file while another reads it tears it
        eta1 = '"model.eta1" = { initial = 2.0, min = 0.2, max = 5.0 }'
        write_case(path.parent, t, cols, eta1, t_end=1.2, dt=0.1, kind="fem")
    MPI.COMM_WORLD.barrier()
    fit = run_fit(path, shared_tmp / "out", comm=MPI.COMM_WORLD, identify=False)
    assert fit["status"] == "converged" and fit["ranks"] == MPI.COMM_WORLD.size
    assert abs(fit["parameters"]["model.eta1"] - 1.0) < 3.0 * fit["standard_errors"]["model.eta1"]
    assert fit["standard_errors"]["model.eta1"] < 0.1
    if MPI.COMM_WORLD.rank == 0:
        assert (shared_tmp / "out" / "run" / "fields.xdmf").is_file()  # the optimum's 2D run


BAD_T = np.linspace(0.0, 1.0, 5)
ONE = '"model.eta1" = { initial = 1.0, min = 0.1, max = 10.0 }'


@pytest.mark.parametrize(
    "t, columns, parameters, kwargs, error, match",
    [
        (BAD_T, {"c": np.array([0, 1, np.nan, 2, 3])}, ONE, {}, FitDataError, "NaN"),
        (np.array([0, 0.5, 0.4, 0.8, 1.0]), {"c": BAD_T}, ONE, {}, FitDataError, "not sorted"),
        (np.array([0, 0.5, 0.5, 0.8, 1.0]), {"c": BAD_T}, ONE, {}, FitDataError, "repeated"),
        (BAD_T * 5.0, {"c": BAD_T}, ONE, {}, TimeRangeError, "outside the run"),
        (BAD_T, {"c": BAD_T}, ONE, {"observables": '["c", "pressure"]'}, UnknownObservableError, "pressure"),
        (BAD_T, {"c": BAD_T}, ONE, {"observables": '["theta"]'}, FitDataError, "no column 'theta'"),
        (BAD_T, {"c": BAD_T}, '"model.eta7" = { initial = 1.0, min = 0.1, max = 10.0 }', {}, UnknownKeyError, "eta7"),
        (
            BAD_T,
            {"c": BAD_T},
            '"model.energy" = { initial = 1.0, min = 0.1, max = 10.0 }',
            {},
            UnknownKeyError,
            "numeric",
        ),
        (BAD_T, {"c": BAD_T}, '"model.eta1" = { initial = 20.0, min = 0.1, max = 10.0 }', {}, BoundsError, "exclude"),
        (BAD_T, {"c": BAD_T}, '"model.eta1" = { initial = 1.0, min = 5.0, max = 2.0 }', {}, BoundsError, "< max"),
        (BAD_T, {"c": BAD_T}, '"model.eta1" = { initial = 1.0, min = -1.0, max = 2.0 }', {}, BoundsError, "rejects"),
        (
            BAD_T[:1],
            {"c": BAD_T[:1]},
            ONE + '\n"model.nu1" = { initial = 0.1, min = 0.0, max = 0.5 }',
            {},
            FitDataError,
            "fewer points than parameters",
        ),
        (BAD_T, {"c": BAD_T}, ONE, {"extra": "tolerance = 1"}, FitFileError, "unknown key 'fit.tolerance'"),
        (BAD_T, {"c": BAD_T}, ONE, {"extra": 'set = ["model.eta1=2.0"]'}, UnknownKeyError, "also set in fit.set"),
    ],
)
def test_bad_fit_input_is_named(tmp_path, t, columns, parameters, kwargs, error, match):
    path = write_case(tmp_path, t, columns, parameters, t_end=1.0, **kwargs)
    with pytest.raises(error, match=match):
        load_fit(path)
    out = tmp_path / "out"
    assert main(["fit", str(path), "--out", str(out)]) == 2
    assert not out.exists()  # nothing is written on bad input


def test_a_stress_at_t0_is_named(tmp_path):
    t = np.array([0.0, 0.5])
    path = write_case(tmp_path, t, {"sigma_xx": t}, ONE, observables='["sigma_xx"]', t_end=1.0)
    with pytest.raises(EvaluationError, match="'sigma_xx' is nan at the data time t = 0.0 .*none at t = 0"):
        run_fit(path, tmp_path / "out", comm=MPI.COMM_SELF)
    assert not (tmp_path / "out").exists()


def test_unknown_region_is_named_before_output(tmp_path):
    t = np.array([0.0, 0.5])
    path = write_case(
        tmp_path, t, {"regions/hinge/c": t}, ONE, observables='["regions/hinge/c"]', t_end=1.0, kind="fem"
    )
    with pytest.raises(UnknownObservableError, match="regions of this mesh: \\['tissue'\\]"):
        run_fit(path, tmp_path / "out", comm=MPI.COMM_WORLD)
    assert not (tmp_path / "out").exists()


def test_a_run_failing_during_the_fit_is_reported_in_fit_json(tmp_path, monkeypatch):
    """The run fails at the fifth evaluation (batched or not, each evaluation's observables pass
    through ``_observables``): fit.json says 'failed' with the run's message, exit 2."""
    t = np.linspace(0.0, 1.0, 6)
    path = write_case(tmp_path, t, {"c": noisy_c(t, 0.01, seed=1)}, ONE, t_end=1.0, dt=0.1)
    calls = {"n": 0}
    original = RunEvaluator._observables

    def failing(self, table):
        calls["n"] += 1
        if calls["n"] >= 5:
            raise EvaluationError("the run at model.eta1 = 3 failed: M lost positive-definiteness at t = 0.5")
        return original(self, table)

    monkeypatch.setattr(RunEvaluator, "_observables", failing)
    out = tmp_path / "out"
    assert main(["fit", str(path), "--out", str(out)]) == 2
    fit = json.loads((out / "fit.json").read_text())
    assert fit["status"] == "failed" and "positive-definiteness" in fit["message"]
    assert fit["parameters"] == {} and fit["evaluations"] == 5  # the failed run counts


# --- weights at their fixed point, rank-aware standard errors, work per evaluation ----------------

TWO = '["c", "sigma_xx"]'
ETA1_NU1_ETA = ETA1_NU1 + '"model.eta" = { initial = 3.0, min = 0.1, max = 50.0 }\n'
NOISE = np.array([0.01, 0.05])  # of c and of sigma_xx: different


def model_data(d: Path, t: np.ndarray, parameters: str, truth: list[float], observables: str = TWO) -> np.ndarray:
    """The scene's observables at ``truth`` (a stress has no closed form to take them from) plus
    seeded noise of standard deviation NOISE per observable."""
    spec = load_fit(write_case(d, t, {n: t for n in json.loads(observables)}, parameters, observables=observables))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        m = ev(truth)
    finally:
        ev.close()
    return m + np.random.default_rng(8).normal(0.0, 1.0, m.shape) * NOISE[: m.shape[1]]


def weighted_gradient(spec, ev, res) -> np.ndarray:
    """|J^T r| / (|J_k| |r|) per parameter at the fit's optimum, with the fit's weights: the cosine
    between the residual and each column (0 at a minimum inside the bounds)."""
    lb, ub = (np.array([getattr(p, b) for p in spec.parameters]) for b in ("min", "max"))
    r_of = Residuals(ev, res.weights.sigma, range(len(res.x)), res.x)
    r, J = r_of(res.x), r_of.jac(res.x, lb, ub)
    return np.abs(J.T @ r) / (np.linalg.norm(J, axis=0) * np.linalg.norm(r))


@pytest.mark.parametrize("given", [(), ("c",)], ids=["both-estimated", "c-given"])
def test_two_observables_fit_at_the_weights_fixed_point(tmp_path, given):
    """c and sigma_xx with noise 0.01 and 0.05, their sigmas estimated (or c's given): the returned
    parameters minimise chi2 for the returned weights (J^T W r = 0), and re-estimating the sigmas
    from the final residuals, sigma_j^2 = SS_j / (n_j (1 - p / n)), gives those weights back."""
    t = np.linspace(0.1, 3.0, 30)
    y = model_data(tmp_path / "truth", t, ETA1_NU1_ETA, [1.0, 0.1, 5.0])
    cols = {"c": y[:, 0], "sigma_xx": y[:, 1], **{f"sigma_{n}": np.full_like(t, 0.01) for n in given}}
    spec = load_fit(write_case(tmp_path / "fit", t, cols, ETA1_NU1_ETA, observables=TWO))
    ev = RunEvaluator(spec, MPI.COMM_SELF)
    try:
        res = fit_parameters(spec, ev)
        cosine = weighted_gradient(spec, ev, res)
    finally:
        ev.close()
    assert res.status == "converged" and res.weight_fits.converged and res.weight_fits.fits > 1
    assert np.all(cosine < 1e-6), cosine  # the fit at the first weights leaves 2e-3 (estimated), 2e-2 (c given)
    n, p = y.size, len(spec.parameters)
    for j, name in enumerate(("c", "sigma_xx")):
        if name in given:
            assert res.weights.source[j] == "data" and np.all(res.weights.sigma[:, j] == 0.01)
            continue
        again = math.sqrt(np.sum((res.model[:, j] - y[:, j]) ** 2) / (len(t) * (1.0 - p / n)))
        assert res.weights.source[j] == "estimated"
        assert np.all(np.abs(res.weights.sigma[:, j] / again - 1.0) <= 1.01 * WEIGHT_RTOL)
        assert again == pytest.approx(NOISE[j], rel=0.35)  # the noise that was added
    assert res.chi2 == pytest.approx(float(np.sum(((res.model - y) / res.weights.sigma) ** 2)), rel=1e-12)
    for k, truth in enumerate((1.0, 0.1, 5.0)):
        assert abs(res.x[k] - truth) < 3.0 * res.standard_errors[k]


def test_weights_that_do_not_settle_are_reported(tmp_path, monkeypatch, caplog):
    """A fixed point not reached in MAX_WEIGHT_FITS fits: a warning, the fit's message and fit.json
    say so; the parameters are still the last fit's, for the weights it used (J^T W r = 0)."""
    monkeypatch.setattr(fit_module, "MAX_WEIGHT_FITS", 2)
    t = np.linspace(0.1, 3.0, 30)
    y = model_data(tmp_path / "truth", t, ETA1_NU1_ETA, [1.0, 0.1, 5.0])
    path = write_case(tmp_path / "fit", t, {"c": y[:, 0], "sigma_xx": y[:, 1]}, ETA1_NU1_ETA, observables=TWO)
    with caplog.at_level(logging.WARNING, logger="epimech"):
        fit = run_fit(path, tmp_path / "out", comm=MPI.COMM_SELF, identify=False)
    assert "did not reach a fixed point in 2 fits" in caplog.text
    assert fit["weights"]["fits"] == 2 and not fit["weights"]["converged"]
    assert fit["weights"]["change"] > fit["weights"]["rtol"] and "fixed point" in fit["message"]


UNSEEN = """
"model.eta1" = { initial = 2.0, min = 0.1, max = 10.0 }
"model.K" = { initial = 10.0, min = 1.0, max = 20.0 }
"model.zeta2" = { initial = 0.3, min = -1.0, max = 1.0 }
"""


@pytest.mark.parametrize("profiles", [True, False], ids=["profiles", "no-profiles"])
def test_a_parameter_the_data_cannot_see_has_no_standard_error(tmp_path, capsys, caplog, profiles):
    """K (inert in the incompressible model) and zeta2 with dmu = 0 (its term is zeta2 dmu) do not
    change c: not identifiable, a null standard error (never +- 0), a warning naming each; eta1 is
    fitted as without them."""
    t = np.linspace(0.0, 3.0, 16)
    path = write_case(tmp_path, t, {"c": noisy_c(t, 0.01, seed=7)}, UNSEEN, dt=0.1)
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING, logger="epimech"):
        assert main(["fit", str(path), "--out", str(out), *([] if profiles else ["--no-profiles"])]) == 0
    fit = json.loads((out / "fit.json").read_text())
    printed = capsys.readouterr().out
    for key in ("model.K", "model.zeta2"):
        assert fit["standard_errors"][key] is None and fit["identifiable"][key] is False
        assert "do not depend on it" in fit["not_identifiable"][key]
        assert f"{key} is not identifiable from these data" in caplog.text
        line = next(s for s in printed.splitlines() if f"{key} =" in s)
        assert "+-" not in line and "not identifiable" in line
        assert fit["correlation"][1 if key == "model.K" else 2][0] is None
        if profiles:
            assert "flat profile" in fit["not_identifiable"][key]
    assert fit["identifiable"]["model.eta1"] is True and "model.eta1" not in fit["not_identifiable"]
    se = fit["standard_errors"]["model.eta1"]
    assert 0.0 < se < 0.05 and abs(fit["parameters"]["model.eta1"] - 1.0) < 3.0 * se
    assert fit["jacobian"]["rank"] == 1


ETA1_ZETA2 = """
"model.eta1" = { initial = 2.0, min = 0.1, max = 10.0 }
"model.zeta2" = { initial = 0.5, min = 0.05, max = 2.0 }
"""
PRODUCT = ETA1_ZETA2 + '"model.dmu" = { initial = 0.8, min = 0.2, max = 4.0 }\n'


def test_parameters_entering_as_a_product_have_no_standard_error(tmp_path, caplog):
    """The active stress is zeta2 dmu (Eq. 15): the Jacobian has rank 2 for 3 parameters; zeta2 and
    dmu get no finite standard error, eta1 its usual one: those of the fit of eta1 and the product
    (zeta2 with dmu = 1 fixed), which reaches the same chi2 with the same product."""
    t = np.linspace(0.1, 3.0, 30)
    y = model_data(tmp_path / "truth", t, PRODUCT, [1.0, 0.3, 1.0])
    cols = {
        "c": y[:, 0],
        "sigma_xx": y[:, 1],
        "sigma_c": np.full_like(t, 0.01),
        "sigma_sigma_xx": np.full_like(t, 0.05),
    }
    fits = {}
    for name, params, extra in (("three", PRODUCT, ""), ("two", ETA1_ZETA2, 'set = ["model.dmu=1.0"]')):
        spec = load_fit(write_case(tmp_path / name, t, cols, params, observables=TWO, extra=extra))
        ev = RunEvaluator(spec, MPI.COMM_SELF)
        try:
            with caplog.at_level(logging.WARNING, logger="epimech"):
                fits[name] = fit_parameters(spec, ev)
        finally:
            ev.close()
    three, two = fits["three"], fits["two"]
    assert three.uncertainty.rank == 2 and list(three.uncertainty.identifiable) == [True, False, False]
    assert not np.any(np.isfinite(three.standard_errors[1:]))
    for key in ("model.zeta2", "model.dmu"):
        assert "only in combinations of model.zeta2, model.dmu" in three.not_identifiable[key]
        assert f"{key} is not identifiable" in caplog.text
    assert two.uncertainty.identifiable.all() and not two.not_identifiable
    assert three.chi2 == pytest.approx(two.chi2, rel=1e-6)
    assert three.x[1] * three.x[2] == pytest.approx(two.x[1], rel=1e-3)
    assert three.x[0] == pytest.approx(two.x[0], rel=1e-4)
    assert three.standard_errors[0] == pytest.approx(two.standard_errors[0], rel=1e-3)
    for k, truth in enumerate((1.0, 0.3)):
        assert abs(two.x[k] - truth) < 3.0 * two.standard_errors[k]


def test_uncertainty_against_closed_forms():
    """Full rank: (J^T J)^-1. Columns a, 2a, b (a product or sum: a null vector (2, -1, 0)): the
    first two have no standard error, the third the variance of b's coefficient with a in the
    model, 1 / (|b|^2 - (a.b)^2 / |a|^2); a zero column likewise. Units of a column do not matter."""
    rng = np.random.default_rng(1)
    a, b, c = rng.normal(size=(3, 40))
    J = np.column_stack([a, b, c])
    u = uncertainty(J)
    full = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    np.testing.assert_allclose(u.standard_errors, full, rtol=1e-10)
    assert u.rank == 3 and u.identifiable.all()
    var_b = 1.0 / (b @ b - (a @ b) ** 2 / (a @ a))
    for cols, bad in (([a, 2.0 * a, b], [0, 1]), ([a, np.zeros(40), b], [1]), ([1e6 * a, 1e-6 * a, b], [0, 1])):
        u = uncertainty(np.column_stack(cols))
        assert u.rank == 2 and np.flatnonzero(~u.identifiable).tolist() == bad
        assert np.all(np.isinf(u.standard_errors[bad])) and np.all(np.isnan(u.correlation[bad, -1]))
        assert u.standard_errors[2] == pytest.approx(math.sqrt(var_b), rel=1e-8)
    scaled = uncertainty(np.column_stack([1e-8 * a, b, c]))  # a tiny column is not a missing one
    assert scaled.identifiable.all() and scaled.standard_errors[0] == pytest.approx(1e8 * full[0], rel=1e-8)


def test_data_stops_keep_sparse_times_and_thin_dense_ones():
    """Data times no closer than dt are all steps' ends; of denser ones, the first and then the last
    within dt of the one kept before: every gap between steps' ends at most dt, few below dt - spacing."""
    sparse = np.array([0.0, 0.13, 0.41, 0.69, 0.97, 1.51, 2.2])
    assert data_stops(sparse, 0.05, 2.2) == sparse[1:-1].tolist()
    assert data_stops(np.array([0.0, 0.5]), 0.05, 0.5) == [] and data_stops(np.array([0.1, 0.5]), 1.0, 0.5) == [0.1]
    assert data_stops(np.arange(0.0, 1.0, 0.05), 0.05, 1.0) == np.arange(0.0, 1.0, 0.05)[1:].tolist()
    for spacing in (0.001, 0.02, 0.03):
        dense = np.arange(0.0, 3.0, spacing)
        kept = np.array(data_stops(dense, 0.05, 3.0))
        gaps = np.diff([0.0, *kept, 3.0])
        assert kept[0] == dense[1] and set(kept) <= set(dense)
        assert np.all(gaps[1:] <= 0.05 + 1e-12) and np.all(gaps[1:-1] > 0.05 - spacing - 1e-12)


def test_work_per_evaluation_does_not_grow_with_the_rows(tmp_path, monkeypatch):
    """Fits of 100 and 3000 rows on [0, 3] with dt = 0.05: every evaluation's run (counted in what
    uniform_series returns) takes at most 2 t_end / dt + 2 steps, and the fits take as many
    evaluations; the dense data's model is the reference Eq. 18 to the scheme's accuracy and, at
    the data times that are steps' ends, the run's rows themselves."""
    calls: list[int] = []
    original = fit_module.uniform_series

    def counted(scenes, times=None, problems=None):
        out = original(scenes, times, problems)
        calls.extend(len(r["series"]["t"]) - 1 for r in out)
        return out

    monkeypatch.setattr(fit_module, "uniform_series", counted)
    evaluations, steps = {}, {}
    for rows in (100, 3000):
        t = np.linspace(0.0, 3.0, rows)
        spec = load_fit(write_case(tmp_path / str(rows), t, {"c": noisy_c(t, 0.01, seed=rows)}, ETA1_NU1))
        ev = RunEvaluator(spec, MPI.COMM_SELF)
        calls.clear()
        try:
            res = fit_parameters(spec, ev)
            exact = ev([1.0, 0.1])[:, 0]
        finally:
            ev.close()
        assert res.status == "converged" and len(calls) == ev.evaluations
        evaluations[rows], steps[rows] = ev.evaluations, max(calls)
        assert np.max(np.abs(exact - stretch_c(t, TRUE, RATE, RATIO))) < 2e-3
    assert max(steps.values()) <= 2 * 3.0 / 0.05 + 2, steps  # one step per row would be 3000
    assert evaluations[3000] <= evaluations[100] + 6, evaluations
