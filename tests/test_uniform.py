"""The uniform-field path against the re-derived closed forms (docs/applications.md)."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from epimech.analysis import closed_forms as cf
from epimech.physics.parameters import junction_strength
from epimech.run.runner import run_loaded
from epimech.scene.schema import load_scene

CE = "demos/scenes/contraction_elongation.toml"
SHEAR = "demos/scenes/shear_flow.toml"
STRETCH = "demos/scenes/stretch_relaxation.toml"
STEADY = ["solver.kind=uniform", "time.steady_tol=1e-13", "time.t_end=400"]


def run(path, overrides, out):
    scene = load_scene(path, overrides)
    summary = run_loaded(scene, out, progress=False)
    with h5py.File(out / "series.h5") as f:
        series = {k: f[k][:] for k in f if isinstance(f[k], h5py.Dataset)}
    return scene, summary, series


@pytest.mark.parametrize(
    "zq, bq, z2, b2, phi",
    [
        (-0.5, 0.05, 0.1, 0.05, math.pi / 2),
        (0.4, -0.3, -0.2, 0.1, math.pi / 2),
        (-1.0, 0.5, 0.3, -0.2, math.pi / 2),
        (-0.6, 0.2, 0.1, 0.1, 0.4),  # signal rotated: the solution rotates with it
    ],
)
def test_ce_steady_state_matches_closed_form(tmp_path, zq, bq, z2, b2, phi):
    scene, summary, s = run(
        CE,
        STEADY
        + [f"model.zetaQ={zq}", f"model.betaQ={bq}", f"model.zeta2={z2}", f"model.beta2={b2}", f"signal.phi={phi}"],
        tmp_path / "r",
    )
    ref = cf.ce_steady(scene.model.as_table(), phi)
    assert summary.info["steady"]
    assert abs(s["c"][-1] - ref["c"]) < 1e-8
    assert abs(s["grad_v"][-1] - ref["grad_v"]).max() < 1e-8
    assert abs(math.sin(s["theta"][-1] - ref["theta"])) < 1e-8
    assert abs(s["sigma"][-1]).max() < 1e-10  # traction-free: the total stress vanishes


def test_ce_flow_and_shape_signs_follow_the_phase_diagram_lines(tmp_path):
    """Across the line betaQ = (1 - nu1)/eta (-zetaQ) the cells turn by 90 degrees (Fig. 4b)."""
    p = load_scene(CE).model.as_table()
    slope = cf.ce_flow_line_slopes(p)["c_zero"]
    out = []
    for k, bq in enumerate((0.5 * slope * 0.5, 1.5 * slope * 0.5)):  # -zetaQ = 0.5: below, above the line
        _, _, s = run(CE, STEADY + ["model.zetaQ=-0.5", f"model.betaQ={bq}"], tmp_path / f"r{k}")
        out.append((s["theta"][-1], s["grad_v"][-1][0, 0]))
    assert abs(out[0][0]) < 1e-12 and abs(out[1][0] - math.pi / 2) < 1e-12  # along x, then along y
    assert out[0][1] > 0 and out[1][1] > 0  # the tissue extends along x in both


def test_stretch_follows_the_c_equation(tmp_path):
    """Eq. 18: dc/dt = 2 (1 - nu1) lambda - 2 Gamma(c) sinh c / eta1 (reference.stretch_c)."""
    ov = ["solver.kind=uniform", "time.dt=0.005", "time.t_end=3.0", "output.series=true"]
    scene, _, s = run(STRETCH, ov, tmp_path / "r")
    p, ld = scene.model.as_table(), scene.loading.as_table()
    ref = cf.stretch_c(s["t"], p, ld["rate"], ld["ratio"])
    assert np.max(np.abs(s["c"] - ref)) < 2e-5  # midpoint rule, dt = 0.005
    # normal stress difference (Eqs. 19-20): sigma_xx - sigma_yy = 2 eta lambda + 2 (1 - nu1) Gamma(c) sinh c
    i = np.searchsorted(s["t"], 1.0)
    c = s["c"][i]  # (sigma of a step is evaluated at the midpoint state: compare where c is smooth)
    M = s["M"][i]
    assert abs(M[0, 0] * M[1, 1] - p["M0"] ** 2) < 1e-12  # det M kept by the midpoint rule
    lhs = s["sigma"][i][0, 0] - s["sigma"][i][1, 1]
    cm = 0.5 * (s["c"][i] + s["c"][i - 1])
    assert abs(lhs - (2 * p["eta"] * ld["rate"] + 2 * (1 - p["nu1"]) * junction_strength(cm, p) * math.sinh(cm))) < 1e-4
    assert s["sigma"][i][1, 1] == pytest.approx(0.0, abs=1e-12) and c > 0


@pytest.mark.parametrize("sigma_b", [0.1, 0.5, 2.0])
def test_shear_passive_matches_closed_form(tmp_path, sigma_b):
    scene, _, s = run(SHEAR, STEADY + [f"loading.sigma_b={sigma_b}"], tmp_path / "r")
    ref = cf.shear_passive_at(sigma_b, scene.model.as_table())
    gd = s["grad_v"][-1][0, 1]
    assert abs(gd - ref["gamma_dot"]) < 1e-8
    assert abs(s["c"][-1] - ref["c"]) < 1e-8
    assert abs(s["theta"][-1] - ref["theta"]) < 1e-8
    assert abs(2 * sigma_b / gd - ref["eta_eff"]) < 1e-7
    assert abs(s["grad_v"][-1][[0, 1, 1], [0, 0, 1]]).max() < 1e-14  # only d_y v_x
    assert abs(s["sigma"][-1][0, 1] - sigma_b) < 1e-12 and abs(s["sigma"][-1][1, 1]) < 1e-12


def test_shear_closed_form_against_the_tensor_ode():
    """Integrate dM/dt = (L - Dr) M + M (L - Dr)^T with gamma_dot from sigma_xy = sigma_b (numpy, Eqs. 2, 8, 15-16)."""
    p = load_scene(SHEAR).model.as_table()
    sb = 0.8

    def parts(m):
        M = np.array([[m[0], m[1]], [m[1], m[2]]])
        Mp = M - 0.5 * np.trace(M) * np.eye(2)
        se = (p["gamma0"] / math.sqrt(2 * np.trace(M)) + 2 * math.pi * p["kappa0"]) * Mp / math.sqrt(np.linalg.det(M))
        gd = 2 * (sb - (1 - p["nu1"]) * se[0, 1]) / p["eta"]
        D = np.array([[0, gd / 2], [gd / 2, 0]])
        Dr = p["nu1"] * D + se / p["eta1"]
        A = np.array([[0, gd], [0, 0]]) - Dr
        return M, A, gd

    def rhs(t, m):
        M, A, _ = parts(m)
        dM = A @ M + M @ A.T
        return [dM[0, 0], dM[0, 1], dM[1, 1]]

    sol = solve_ivp(rhs, (0, 80), [p["M0"], 0, p["M0"]], method="LSODA", rtol=1e-12, atol=1e-14)
    M, _, gd = parts(sol.y[:, -1])
    c = math.acosh(np.trace(M) / (2 * math.sqrt(np.linalg.det(M))))
    theta = 0.5 * math.atan2(2 * M[0, 1], M[0, 0] - M[1, 1])
    ref = cf.shear_passive_at(sb, p)
    assert abs(gd - ref["gamma_dot"]) < 1e-8 and abs(c - ref["c"]) < 1e-6 and abs(theta - ref["theta"]) < 1e-8


def test_shear_thinning_limits_and_slope(tmp_path):
    """eta_eff -> eta, tanh c -> 1 - nu1, eta_eff - eta ~ gamma_dot^-2 (Fig. S3).

    The power law is reached only for gamma_dot >~ 30 tau_r^-1 here (the amplitude still changes by
    10 % between gamma_dot = 8 and 30). The midpoint rule is needed: backward Euler lets det M
    drift during the fast start, and the steady state then belongs to another cell area.
    """
    gd, dev, cs = [], [], []
    for k, sb in enumerate((80.0, 160.0, 320.0)):
        scene, _, s = run(SHEAR, STEADY + [f"loading.sigma_b={sb}", "time.dt=0.05"], tmp_path / f"r{k}")
        g = s["grad_v"][-1][0, 1]
        gd.append(g)
        dev.append(2 * sb / g - scene.model.as_table()["eta"])
        cs.append(s["c"][-1])
    p = scene.model.as_table()
    slope = np.polyfit(np.log(gd), np.log(dev), 1)[0]
    assert abs(slope + 2) < 0.05
    assert dev[-1] < 1e-3 * p["eta"]
    assert abs(math.tanh(cs[-1]) - (1 - p["nu1"])) < 2e-4
    # and the approach: (1 - nu1)^2 - tanh^2 c = (eta_eff - eta) / eta1 exactly (not the SI's half of it)
    assert (1 - p["nu1"]) ** 2 - math.tanh(cs[-1]) ** 2 == pytest.approx(dev[-1] / p["eta1"], rel=1e-6)
    # the re-derived amplitude: eta_eff - eta -> 4 Gamma(c_inf)^2 sinh^2 c_inf / (eta1 gamma_dot^2)
    assert dev[-1] * gd[-1] ** 2 == pytest.approx(cf.eta_eff_asymptote(p), rel=2e-3)


def test_active_driven_shear(tmp_path):
    """sigma_b = zetaQ = zeta2 = beta2 = 0, betaQ > 0, phi = 3 pi / 4: oriented rearrangements shear the tissue."""
    phi = 3 * math.pi / 4
    scene, _, s = run(
        SHEAR, STEADY + ["loading.sigma_b=0.0", "model.betaQ=0.3", "model.dmu=1.0", f"signal.phi={phi}"], tmp_path / "r"
    )
    ref = cf.shear_steady(scene.model.as_table(), 0.0, phi)
    gd = s["grad_v"][-1][0, 1]
    assert gd > 0.01
    assert abs(gd - ref["gamma_dot"]) < 1e-8 and abs(s["c"][-1] - ref["c"]) < 1e-8
    assert abs(gd - cf.shear_rate_formula(s["c"][-1], s["theta"][-1], scene.model.as_table(), 0.0, phi)) < 1e-8


def test_active_shear_with_every_term_and_the_corrected_formula(tmp_path):
    ov = [
        "loading.sigma_b=0.3",
        "model.betaQ=0.2",
        "model.zetaQ=-0.3",
        "model.zeta2=0.2",
        "model.beta2=0.1",
        "model.dmu=1.0",
        "signal.phi=1.0",
    ]
    scene, _, s = run(SHEAR, STEADY + ov, tmp_path / "r")
    p = scene.model.as_table()
    c, theta, gd = s["c"][-1], s["theta"][-1], s["grad_v"][-1][0, 1]
    assert abs(gd - cf.shear_rate_formula(c, theta, p, 0.3, 1.0)) < 1e-8
    ref = cf.shear_steady(p, 0.3, 1.0)
    assert abs(gd - ref["gamma_dot"]) < 1e-8 and abs(c - ref["c"]) < 1e-8
    # the SI's printed numerator ((zetaQ - (1-nu1) eta1 betaQ) sin 2phi, (zeta2 - 2 eta1 (1-nu1) beta2)) differs
    nu1, eta1 = p["nu1"], p["eta1"]
    printed = (
        2
        * (
            0.3
            + (p["zetaQ"] - (1 - nu1) * eta1 * p["betaQ"]) * math.sin(2.0)
            + (p["zeta2"] - 2 * eta1 * (1 - nu1) * p["beta2"]) * p["M0"] * math.sinh(c) * math.sin(2 * theta)
        )
        / (p["eta"] + (1 - nu1) * eta1 * (1 - nu1 - math.tanh(c) * math.cos(2 * theta)))
    )
    assert abs(printed - gd) > 1e-3


def test_active_stress_shifts_the_boundary_stress_with_a_plus_sign(tmp_path):
    """The active stress -zetaQ dmu Q acts as the boundary stress sigma'_b = sigma_b + zetaQ dmu sin 2phi / 2
    (Eq. C23; the SI's text prints a minus): a shear run with zetaQ equals one without it at that sigma'_b,
    and not one at the SI's sigma_b - zetaQ dmu sin 2phi / 2."""
    base = STEADY + ["model.betaQ=0.2", "model.zeta2=0.2", "model.beta2=0.1", "model.dmu=1.0", "signal.phi=1.0"]
    shift = -0.3 * math.sin(2.0) / 2
    runs = {
        name: run(SHEAR, base + ov, tmp_path / name)[2]
        for name, ov in (
            ("active", ["loading.sigma_b=0.3", "model.zetaQ=-0.3"]),
            ("plus", [f"loading.sigma_b={0.3 + shift!r}", "model.zetaQ=0.0"]),
            ("minus", [f"loading.sigma_b={0.3 - shift!r}", "model.zetaQ=0.0"]),
        )
    }
    gd = {k: s["grad_v"][-1][0, 1] for k, s in runs.items()}
    assert abs(gd["active"] - gd["plus"]) < 1e-9
    assert abs(runs["active"]["c"][-1] - runs["plus"]["c"][-1]) < 1e-9
    assert abs(gd["active"] - gd["minus"]) > 1e-2


def test_bad_uniform_and_frame_requests_are_named(tmp_path):
    from epimech.errors import EpimechError

    with pytest.raises(EpimechError, match="needs a loading with a uniform solution"):
        run(STRETCH, ["solver.kind=uniform", "loading.type=none"], tmp_path / "a")
    with pytest.raises(EpimechError, match="periodic in x needs discretisation.frame = 'eulerian'"):
        run(SHEAR, ["discretisation.frame=lagrangian"], tmp_path / "b")
    with pytest.raises(EpimechError, match="loading.sigma_b"):
        load_scene(SHEAR, ["loading.sigma_b=nan"])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def run_series(scene, out):
    """The point's own single run as `epimech run` makes it (run_loaded): the reference of a batch."""
    from epimech.errors import EpimechError

    error = None
    try:
        run_loaded(scene, out, progress=False, quiet=True)
    except EpimechError as e:
        error = str(e)
    with h5py.File(out / "series.h5") as f:
        return {k: f[k][:] for k in f}, error


BATCHES = {
    "contraction-elongation, per-point dt and t_end": (
        CE,
        ["solver.kind=uniform", "time.steady_tol=1e-10"],
        [
            ["model.zetaQ=-0.5", "model.betaQ=0.05"],
            ["model.zetaQ=0.7", "model.betaQ=-0.2", "time.dt=0.13", "signal.phi=0.3"],
            ["model.zetaQ=-0.2", "model.betaQ=0.3", "time.t_end=7.5", "time.dt=0.5"],
        ],
    ),
    "stretch, midpoint, breakpoints per point": (
        STRETCH,
        ["solver.kind=uniform", "output.interval=0"],
        [["loading.rate=1.0"], ["loading.rate=2.5", "time.breakpoints=[4.0]"]],
    ),
    "stretch, BDF2 restarted at the breakpoint": (
        STRETCH,
        ["solver.kind=uniform", "output.interval=0", "time.scheme=bdf2", "time.t_end=3.0"],
        [["loading.rate=1.0"], ["loading.rate=3.0", "time.dt=0.03"]],
    ),
    **{
        f"stretch, {scheme}, mixed breakpoint counts": (
            STRETCH,
            ["solver.kind=uniform", "output.interval=0", f"time.scheme={scheme}", "time.t_end=1.0"],
            [  # breakpoints: none (the stretch ends after t_end), the stretch's end, and it with two more
                ["loading.rate=1.0", "time.dt=0.05"],
                ["loading.rate=3.0", "time.dt=0.05"],
                ["loading.rate=3.0", "time.dt=0.04", "time.breakpoints=[0.2, 0.7]"],
            ],
        )
        for scheme in ("bdf2", "midpoint", "backward_euler")
    },
    "shear, backward Euler": (
        SHEAR,
        ["solver.kind=uniform", "time.scheme=backward_euler"],
        [["loading.sigma_b=0.2"], ["loading.sigma_b=1.0", "model.eta=2.0"]],
    ),
    "failed points are isolated": (
        SHEAR,
        ["solver.kind=uniform", "time.dt=5.0", "time.max_cutbacks=0", "time.t_end=20.0"],
        [["loading.sigma_b=0.5"], ["loading.sigma_b=50.0"], ["loading.sigma_b=1.0"], ["loading.sigma_b=80.0"]],
    ),
}


@pytest.mark.parametrize("case", list(BATCHES))
def test_batched_points_equal_single_point_runs(tmp_path, case):
    """Every point of one batch: the same series as its own run (every column, to 1e-10), the same
    error where that run fails, while the other points go on."""
    from epimech.run.uniform.batch import FAILED, UniformBatch
    from epimech.run.uniform.rows import series_rows

    path, common, points = BATCHES[case]
    scenes = [load_scene(path, common + p) for p in points]
    batch = UniformBatch(scenes, record=True).run()
    errors = []
    for i, scene in enumerate(scenes):
        run, error = run_series(scene, tmp_path / f"run{i}")  # `epimech run` of the point alone
        errors.append(error)
        assert batch.errors[i] == error
        assert (batch.status[i] == FAILED) == (error is not None)
        rows = series_rows(batch, i)
        assert len(rows) == len(run["t"])
        for k, col in run.items():
            got = np.array([r[k] for r in rows])
            assert np.allclose(got, col, rtol=0, atol=1e-10, equal_nan=True), (i, k)
    if case == "failed points are isolated":
        assert errors[1] and errors[3] and not errors[0] and not errors[2]
        assert "did not converge" in errors[1]


def test_in_memory_uniform_runs_equal_the_run_directory(tmp_path):
    """run_uniform / uniform_series (the fitting API): the series of `epimech run`, at given times
    linear between the steps; many parameter sets in one call."""
    from epimech.run.uniform.memory import run_uniform, uniform_series

    _, _, series = run(STRETCH, ["solver.kind=uniform", "model.eta=3.0"], tmp_path / "dir")
    full = run_uniform(STRETCH, ["model.eta=3.0"])
    assert full["status"] == "completed" and full["error"] is None
    for k in ("t", "c", "M", "sigma"):
        assert np.allclose(full["series"][k], series[k], rtol=0, atol=1e-10, equal_nan=True)
    times = [0.01, 1.0, 1.005, 5.5]
    at = run_uniform(STRETCH, ["model.eta=3.0"], times=times)["series"]
    assert np.allclose(at["c"], np.interp(times, series["t"], series["c"]), rtol=0, atol=1e-10)
    assert np.allclose(at["M"][:, 0, 0], np.interp(times, series["t"], series["M"][:, 0, 0]), rtol=0, atol=1e-10)
    scenes = [load_scene(STRETCH, ["solver.kind=uniform", f"model.eta={e}"]) for e in (3.0, 1.0, 8.0)]
    scenes[1:] = [load_scene(STRETCH, ["solver.kind=uniform", f"model.eta1={e}"]) for e in (0.5, 2.0)]
    many = uniform_series(scenes, times)
    assert np.array_equal(many[0]["series"]["c"], at["c"])
    assert many[1]["series"]["c"][-1] != many[2]["series"]["c"][-1]
