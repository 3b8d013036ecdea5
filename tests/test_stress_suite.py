"""The fast subset of the stress-test suite (benchmarks/stress_suite.py): every run completes with a
finite SPD M or stops with a named failure; the log formulation never loses SPD and is the more
accurate one at large deformation; the thresholds behave as derived."""

from __future__ import annotations

import math

import pytest
from runs import load_benchmark

suite = load_benchmark("stress_suite")


def test_thresholds_as_derived():
    """Shape: Gamma(0) = gamma0 / (2 sqrt M0) + 2 pi kappa0 = 0; area: dP/dA = 0 with P = -df/dA by
    finite differences of f(A) = K/2 (A - A0)^2 + gamma0 sqrt(pi A cosh c) + 2 pi kappa0 A cosh c."""
    from epimech.physics.parameters import junction_strength

    g = suite.shape_threshold()
    assert junction_strength(0.0, {"gamma0": g, "M0": suite.M0, "kappa0": suite.KAPPA0}) == pytest.approx(0, abs=1e-15)
    for c in (0.0, 0.7):
        g_a = suite.area_threshold(c=c)
        A0 = suite.rest_area_A0(g_a)

        def f(A, A0=A0, g_a=g_a, c=c):  # this iteration's values, bound now
            return (
                0.5 * suite.K_AREA * (A - A0) ** 2
                + g_a * math.sqrt(math.pi * A * math.cosh(c))
                + 2 * math.pi * suite.KAPPA0 * A * math.cosh(c)
            )

        h = 1e-4
        if c == 0.0:
            assert (f(1 + h) - f(1 - h)) / (2 * h) == pytest.approx(0.0, abs=1e-6)  # P(A = 1) = 0: at rest
        assert (f(1 + h) - 2 * f(1) + f(1 - h)) / h**2 == pytest.approx(0.0, abs=1e-5)  # dP/dA = -f''(A) = 0


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    work = tmp_path_factory.mktemp("stress")
    out = {}
    for case in suite.cases(fast=True, schemes=("midpoint", "backward_euler")):
        for form in ("direct", "log"):
            out[(case.group, case.name, form)] = suite.run_case(case, form, work)
    return out


def test_every_run_completes_spd_or_stops_with_a_named_failure(outcomes):
    for key, o in outcomes.items():
        assert not o.violation, (key, o.violation)
        assert o.outcome == "completed" or o.message, key
        if o.formulation == "log" and o.outcome != "refused":
            assert o.spd and o.min_eig_M > 0, key  # every row of every log run, failed ones included


def test_log_formulation_more_accurate_at_large_stretch(outcomes):
    """a = 20 at lambda tau_r = 50 (c up to ~5): log M is integrated as c itself, M by its Cayley map."""
    key = ("stretch", "a=20 lam=50 dt=0.1 midpoint")
    d, g = outcomes[(*key, "direct")], outcomes[(*key, "log")]
    assert d.outcome == g.outcome == "completed"
    assert g.c_max > 4.5
    assert g.error_c < 0.5 * d.error_c


def test_below_the_shape_threshold_follows_the_reduced_equation(outcomes):
    """gamma0 = 1.1 x threshold: c relaxes towards c* > 0, as the reduced equation (Gamma(c) < 0 near 0)."""
    for form in ("direct", "log"):
        o = outcomes[("shape", "gamma0 = 1.1 x threshold (below)", form)]
        assert o.outcome == "completed" and o.error_c < 5e-3


def test_above_the_area_threshold_the_area_runs_away(outcomes):
    """Compressible, gamma0 = 1.1 x the area threshold: the small stretch's area perturbation grows."""
    for form in ("direct", "log"):
        o = outcomes[("area", "gamma0 = 1.1 x threshold (above)", form)]
        assert o.outcome == "completed" or o.message
        assert abs(o.area_change) > 0.05


def test_bad_input_is_refused_by_name_and_the_rotation_tie_is_exact(outcomes):
    """The input group (issue 16): each bad input refused before any step with its named error; the
    oblique contraction-elongation on a 2 x 1 box does not rotate (theta and L_xy - L_yx as uniform)."""
    group = {k: o for k, o in outcomes.items() if k[0] == "input"}
    refused = [o for o in group.values() if o.outcome == "refused"]
    assert len(refused) == 2 * 6 and all(not o.violation and o.steps == 0 for o in refused)
    for form in ("direct", "log"):
        o = group[("input", "CE 2 x 1 box, phi = 0.7: 2D = uniform", form)]
        assert o.outcome == "completed" and o.diff_uniform < 1e-8
