"""Stability analysis (epimech.analysis.stability): closed forms derived in docs/stability.md vs the energy itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from epimech.analysis import stability as st
from epimech.cli import main as cli_main
from epimech.discretisation.pointwise import PointwiseExpression
from epimech.physics.energy import (
    HEXAGON_FACTOR,
    energy_density_from_perimeter,
    perimeter_euler2,
    perimeter_exact,
    perimeter_isotropic,
)

import ufl

SQRT_PI = math.sqrt(math.pi)
NAMED = [("isotropic", False), ("euler2", False), ("euler2", True), ("exact", False)]


def ramanujan_perimeter(M):
    """pi [3 (a + b) - sqrt((3a + b)(a + 3b))], written with a + b = sqrt(tr M + 2 sqrt(det M))."""
    s = ufl.sqrt(ufl.det(M))
    return math.pi * (3.0 * ufl.sqrt(ufl.tr(M) + 2.0 * s) - ufl.sqrt(3.0 * ufl.tr(M) + 10.0 * s))


def ramanujan_energy(M, c):
    return energy_density_from_perimeter(M, c, ramanujan_perimeter)


def ramanujan_l(c):
    """l(c) = L / sqrt(A) for the Ramanujan perimeter at semi-axes sqrt(A/pi) e^{+-c/2} (derived by hand)."""
    return SQRT_PI * (6.0 * math.cosh(c / 2.0) - math.sqrt(6.0 * math.cosh(c) + 10.0))


@pytest.fixture(scope="module")
def lands():
    out = {(n, h): st.EnergyLandscape(n, h) for n, h in NAMED}
    out["ramanujan"] = st.EnergyLandscape(ramanujan_energy)
    return out


@pytest.mark.parametrize("name,hexagon", NAMED)
@pytest.mark.parametrize("c", [0.0, 0.8, 1.7])
def test_area_threshold_closed_form_matches_energy(lands, name, hexagon, c):
    A, K = 1.7, 3.0
    for kappa0 in (0.0, 0.05):  # the contractility term is linear in A: no effect on the threshold
        g = st.area_threshold(lands[name, hexagon], A, c, K=K, kappa0=kappa0)
        assert g / (K * A**1.5) == pytest.approx(float(st.area_threshold_closed(c, name, hexagon)), rel=1e-10)


def test_area_threshold_isotropic_closed_form_and_printed_formula():
    c = np.array([0.0, 0.5, 1.0, 2.0])
    assert st.area_threshold_closed(c) == pytest.approx(4.0 / np.sqrt(math.pi * np.cosh(c)), rel=1e-14)
    printed = st.area_threshold_printed(c)
    assert printed[0] == pytest.approx(4.0 / SQRT_PI)
    # printed 4/(sqrt(pi) cosh c) is off by the factor sqrt(cosh c) for c != 0
    assert st.area_threshold_closed(c[1:]) / printed[1:] == pytest.approx(np.sqrt(np.cosh(c[1:])), rel=1e-14)


def test_exact_perimeter_changes_area_threshold_only_for_c_nonzero(lands):
    K, A = 1.0, 1.0
    iso, ex = lands["isotropic", False], lands["exact", False]
    assert st.area_threshold(ex, A, 0.0, K=K) == pytest.approx(st.area_threshold(iso, A, 0.0, K=K), rel=1e-12)
    assert st.area_threshold(ex, A, 1.0, K=K) > 1.03 * st.area_threshold(iso, A, 1.0, K=K)


@pytest.mark.parametrize("name,hexagon", NAMED)
def test_shape_threshold_closed_form_matches_energy(lands, name, hexagon):
    ch = HEXAGON_FACTOR if hexagon else 1.0
    for A, kappa0 in ((1.0, 0.4 / (2 * math.pi)), (2.3, 0.07)):
        g = st.shape_threshold(lands[name, hexagon], A, kappa0=kappa0)
        assert g == pytest.approx(-4.0 * SQRT_PI * ch * kappa0 * math.sqrt(A), rel=1e-10)
        kb = kappa0 / A  # K = 1
        assert g / A**1.5 == pytest.approx(float(st.shape_threshold_closed(kb, name, hexagon)), rel=1e-10)


def test_general_perimeter_thresholds_user_callable(lands):
    """gamma0_bar < 8 / l(c) and gamma0_bar > -2 l(0) kappa0_bar for a perimeter not in epimech."""
    land = lands["ramanujan"]
    for c in (0.0, 1.2):
        assert st.area_threshold(land, 1.4, c, K=2.0) / (2.0 * 1.4**1.5) == pytest.approx(
            8.0 / ramanujan_l(c), rel=1e-10
        )
    assert st.shape_threshold(land, 1.4, kappa0=0.1) == pytest.approx(
        -2.0 * ramanujan_l(0.0) * 0.1 * math.sqrt(1.4), rel=1e-10
    )


def test_curvatures_match_finite_differences(lands):
    """ufl.diff second derivatives vs central differences, h = 1e-3: error ~h^2 f''''/12 < 1e-6."""
    kw = {"K": 1.3, "A0": 0.9, "gamma0": 0.4, "kappa0": 0.08}
    h = 1e-3
    for land in (lands["exact", False], lands["ramanujan"]):
        A, c = 1.1, 0.6

        def f(a: float, x: float, land=land) -> float:
            return land.evaluate(a, x, **kw)["f"]

        v = land.evaluate(A, c, **kw)
        assert v["f_AA"] == pytest.approx((f(A + h, c) - 2 * f(A, c) + f(A - h, c)) / h**2, abs=1e-6)
        assert v["f_cc"] == pytest.approx((f(A, c + h) - 2 * f(A, c) + f(A, c - h)) / h**2, abs=1e-6)
        assert v["f_Ac"] == pytest.approx(
            (f(A + h, c + h) - f(A + h, c - h) - f(A - h, c + h) + f(A - h, c - h)) / (4 * h * h), abs=1e-6
        )
        assert v["F"] * A == pytest.approx(v["f"], rel=1e-14)


def test_energy_per_cell_closed_form(lands):
    """f = K/2 (A - A0)^2 + gamma0 sqrt(pi A cosh c) + 2 pi kappa0 A cosh c (Eq. A9, isotropic)."""
    K, A0, g, k = 2.0, 0.8, -0.3, 0.05
    for A, c in ((0.5, 0.0), (1.3, 0.9)):
        f = lands["isotropic", False].evaluate(A, c, K=K, A0=A0, gamma0=g, kappa0=k)["f"]
        assert f == pytest.approx(
            K / 2 * (A - A0) ** 2 + g * math.sqrt(math.pi * A * math.cosh(c)) + 2 * math.pi * k * A * math.cosh(c),
            rel=1e-13,
        )


def test_non_affine_energy_is_refused():
    def quadratic_in_gamma0(M, c):
        return energy_density_from_perimeter(M, c, perimeter_isotropic) + c["gamma0"] ** 2 * perimeter_isotropic(M)

    land = st.EnergyLandscape(quadratic_in_gamma0)
    with pytest.raises(st.StabilityError, match="not affine in gamma0"):
        st.shape_threshold(land, 1.0, kappa0=0.1)


# --- phase diagram ---------------------------------------------------------------------------------

BOUNDARY_POINTS = []
for kb in (0.02, 0.1):
    gs = -4.0 * SQRT_PI * kb
    BOUNDARY_POINTS += [(gs - 0.02, kb, "elongated"), (gs + 0.02, kb, "homogeneous")]
    BOUNDARY_POINTS += [(4 / SQRT_PI - 0.02, kb, "homogeneous"), (4 / SQRT_PI + 0.02, kb, "area-unstable")]


@pytest.mark.parametrize("gb,kb,expected", BOUNDARY_POINTS)
@pytest.mark.parametrize("name", ["isotropic", "exact"])
def test_regimes_on_either_side_of_each_boundary(lands, gb, kb, expected, name):
    land = lands[name, False]
    assert st.regime_closed(gb, kb, name) == expected
    A, K = 1.6, 2.5  # the regimes depend on the reduced parameters only
    kw = {"K": K, "A0": 0.7, "gamma0": gb * K * A**1.5, "kappa0": kb * K * A}
    gs = st.ground_state(land, A, **kw)
    assert gs.regime == expected
    F = lambda x: land.evaluate(A, x, **kw)["F"]  # noqa: E731
    f = lambda a: land.evaluate(a, 0.0, **kw)["f"]  # noqa: E731
    cs = np.linspace(0.02, 3.0, 150)
    if expected == "elongated":
        assert gs.c_star == pytest.approx(st.elongation_closed(gb, kb, name), abs=1e-8)
        assert gs.c_star > 0.05
        assert F(gs.c_star) < F(0.0) and all(F(gs.c_star) <= F(x) + 1e-14 for x in cs)
    else:
        assert gs.c_star == 0.0 and all(F(x) > F(0.0) for x in cs)
    # concavity in A: splitting cells into two areas A +- d (same total) lowers f only when area-unstable
    d = 0.01 * A
    split = 0.5 * (f(A + d) + f(A - d)) - f(A)
    assert (split < 0.0) == (expected == "area-unstable")


def test_elongated_state_closed_form_isotropic():
    gb, kb = -1.5 / SQRT_PI, 0.6 / (2 * math.pi)  # Fig. 2d, A = K = 1
    assert st.elongation_closed(gb, kb) == pytest.approx(math.acosh((1.5 / 1.2) ** 2), rel=1e-14)
    assert st.elongation_closed(-0.1, 0.0) == math.inf
    land = st.EnergyLandscape("isotropic")
    gs = st.ground_state(land, 1.0, K=1.0, gamma0=-0.1, kappa0=0.0)
    assert gs.regime == "elongated" and math.isinf(gs.c_star)


def test_phase_diagram_grid_matches_closed_form(lands):
    g = np.array([-1.0, -0.2, 1.0, 2.4])
    k = np.array([0.0, 0.05, 0.2])
    codes = st.phase_diagram(g, k, lands["isotropic", False], n_scan=25)
    expected = [
        ["elongated", "elongated", "homogeneous", "area-unstable"],
        ["elongated", "homogeneous", "homogeneous", "area-unstable"],
        ["homogeneous", "homogeneous", "homogeneous", "area-unstable"],
    ]
    assert [[st.REGIMES[x] for x in row] for row in codes] == expected


# --- scene report and CLI --------------------------------------------------------------------------


def model(**kw):
    from epimech.scene.schema import load_scene

    return load_scene(raw={}, overrides=[f"model.{k}={v}" for k, v in kw.items()]).model.as_table()


def test_relative_margin_is_one_minus_x_over_one_plus_x():
    K, A = 10.0, 1.0
    g_crit = 4.0 / SQRT_PI * K * A**1.5
    rep = st.analyse(model(incompressible="false", K=K, gamma0=0.5 * g_crit))
    assert rep.area.gamma0_crit == pytest.approx(g_crit, rel=1e-12)
    assert rep.area.relative == pytest.approx((1 - 0.5) / (1 + 0.5), rel=1e-10)
    k = 0.0636619772367581
    gs = -4.0 * SQRT_PI * k
    rep = st.analyse(model(gamma0=0.95 * gs))
    assert not rep.area.applicable and rep.regime == "homogeneous"
    assert rep.shape.relative == pytest.approx(0.05 / 1.95, rel=1e-9)
    assert rep.shape.near() and any("near the shape threshold" in w for w in rep.warnings)


def test_cli_stability(capsys):
    assert cli_main(["stability"]) == 0
    out = capsys.readouterr().out
    assert "regime: homogeneous" in out and "gamma0_c = -0.451352" in out
    assert cli_main(["stability", "--set", "model.gamma0=-0.6"]) == 0
    assert "regime: elongated" in capsys.readouterr().out
    assert (
        cli_main(
            ["stability", "--set", "model.incompressible=false", "--set", "model.K=1", "--set", "model.gamma0=2.2"]
        )
        == 0
    )
    cap = capsys.readouterr()
    assert "regime: homogeneous" in cap.out and "near the area threshold" in cap.err
    assert cli_main(["stability", "--set", "model.gamma00=1"]) == 2
    assert "model.gamma00" in capsys.readouterr().err


def test_euler_perimeters_at_b_to_zero():
    """Euler zero order at b = 0: pi sqrt(2) a; second order: (15/16) pi sqrt(2) a (h = 1); exact: 4a,
    approached as 4a [1 + (b/a)^2/2 (ln(4a/b) - 1/2)] (E(m) near m = 1)."""

    def build(x):
        M = ufl.as_matrix([[x["a"] ** 2, 0.0], [0.0, x["b"] ** 2]])
        return ufl.as_vector([perimeter_isotropic(M), perimeter_euler2(M), perimeter_exact(M)])

    L = PointwiseExpression(build, {"a": (), "b": ()})
    for a in (1.0, 2.5):
        L0, L2, _ = L(a=a, b=0.0)
        assert pytest.approx(math.pi * math.sqrt(2) * a, rel=1e-14) == L0
        assert pytest.approx(15 / 16 * math.pi * math.sqrt(2) * a, rel=1e-14) == L2
        assert L0 / (4 * a) - 1 == pytest.approx(0.110720735, abs=1e-9)
        assert L2 / (4 * a) - 1 == pytest.approx(0.041300689, abs=1e-9)
        for r in (1e-3, 1e-4):
            b = r * a
            assert L(a=a, b=b)[2] == pytest.approx(4 * a * (1 + r * r / 2 * (math.log(4 / r) - 0.5)), rel=1e-10)


# --- cross-checks against the tensor equations -----------------------------------------------------


@pytest.mark.parametrize("name", ["isotropic", "euler2", "exact"])
def test_pressure_and_shear_stress_are_the_landscape_slopes(lands, name):
    """tr(sigma_e)/2 = df/dA (P = -df/dA, Eq. A10) and sigma_e : Theta / 2 = dF/dc, with sigma_e from stress.py."""
    from epimech.physics.energy import resolve_energy
    from epimech.physics.stress import elastic_stress
    from epimech.physics.tensors import shape_tensor

    energy = resolve_energy(name)
    names = ("K", "A0", "gamma0", "kappa0")

    def build(x):
        M = shape_tensor(x["A"] / math.pi, x["c"])
        s = elastic_stress(energy, M, {k: x[k] for k in names})
        return ufl.as_vector([0.5 * ufl.tr(s), 0.5 * (s[0, 0] - s[1, 1])])  # Theta = diag(1, -1)

    stress = PointwiseExpression(build, {k: () for k in ("A", "c", *names)})
    kw = {"K": 1.5, "A0": 0.8, "gamma0": -0.3, "kappa0": 0.09}
    for A, c in ((0.7, 0.0), (1.2, 0.9)):
        half_tr, half_theta = stress(A=A, c=c, **kw)
        v = lands[name, False].evaluate(A, c, **kw)
        assert half_tr == pytest.approx(v["f_A"], rel=1e-12)
        assert half_theta == pytest.approx(v["f_c"] / A, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("g_sqrt_pi", [-1.5, -1.0])
def test_rearrangement_relaxation_ends_in_the_ground_state(g_sqrt_pi):
    """Integrate dM/dt = -(D_r M + M D_r), D_r = sigma_e'/eta1 (Eqs. 2, 16, L = 0) from c = 0.05 (model.py):
    c(t) must end at the ground state c* of Fig. 2d's parameters (A = 1, 2 pi kappa0 = 0.6)."""
    import scipy.integrate

    from epimech.physics.model import TissueModel
    from epimech.physics.tensors import shape_anisotropy, shape_tensor

    def build(x):
        m = TissueModel.from_values({"gamma0": 1.0, "kappa0": 1.0, "eta1": 1.0}, lambda n, v: x[n], energy="isotropic")
        rate = m.shape_rate(ufl.as_matrix([[0.0, 0.0], [0.0, 0.0]]), x["M"])
        return {"rate": rate, "c": shape_anisotropy(x["M"])[1]}

    ev = PointwiseExpression(build, {"M": (2, 2), "gamma0": (), "kappa0": (), "eta1": ()})
    gamma0, kappa0 = g_sqrt_pi / SQRT_PI, 0.6 / (2 * math.pi)
    M_init = PointwiseExpression(lambda x: shape_tensor(x["M0"], x["c"]), {"M0": (), "c": ()})(M0=1 / math.pi, c=0.05)

    def rhs(t, y):
        return ev(M=y.reshape(2, 2), gamma0=gamma0, kappa0=kappa0, eta1=1.0)["rate"].ravel()

    sol = scipy.integrate.solve_ivp(rhs, (0.0, 300.0), M_init.ravel(), method="LSODA", rtol=1e-10, atol=1e-13)
    M_end = sol.y[:, -1].reshape(2, 2)
    c_end = float(ev(M=M_end, gamma0=gamma0, kappa0=kappa0, eta1=1.0)["c"])
    assert np.linalg.det(M_end) == pytest.approx(1 / math.pi**2, rel=1e-8)  # tr D_r = 0: area kept
    expected = st.elongation_closed(g_sqrt_pi / SQRT_PI, 0.6 / (2 * math.pi))
    assert c_end == pytest.approx(expected, abs=1e-6)
    assert (expected > 0) == (g_sqrt_pi < -1.2)


@pytest.mark.mpi
def test_analysis_is_rank_local_and_identical_on_every_rank():
    """The analysis compiles on COMM_SELF: under mpiexec every rank gets the closed-form thresholds."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    rep = st.analyse(model(incompressible="false", K=2.0, gamma0=-0.3 - 0.01 * comm.rank))
    values = np.array([rep.area.gamma0_crit, rep.shape.gamma0_crit])
    expected = np.array([4 / SQRT_PI * 2.0, -4 * SQRT_PI * 0.0636619772367581])
    assert comm.allreduce(float(np.max(np.abs(values - expected))), op=MPI.MAX) < 1e-12
    gathered = comm.allgather(values.tolist())
    assert all(v == gathered[0] for v in gathered)  # bit-identical on every rank


def test_shape_slope_is_junction_strength_times_sinh(lands):
    """dF/dc = Gamma(c) sinh c for the isotropic energy (Eq. 18's Gamma, parameters.junction_strength)."""
    from epimech.physics.parameters import junction_strength

    p = {"gamma0": -0.2, "kappa0": 0.07, "M0": 0.4}
    A = math.pi * p["M0"]
    for c in (0.3, 1.1):
        v = lands["isotropic", False].evaluate(A, c, gamma0=p["gamma0"], kappa0=p["kappa0"])
        assert v["f_c"] / A == pytest.approx(junction_strength(c, p) * math.sinh(c), rel=1e-12)
