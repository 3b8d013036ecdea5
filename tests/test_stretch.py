"""The stretch-relaxation scene (paper Fig. 3) against the reduced equation (Eq. 18, derived)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runs import read_series, run_raw, stretch_scene

from epimech.analysis.closed_forms import stretch_c
from epimech.physics.parameters import DEFAULTS


@pytest.mark.mpi
def test_stretch_relaxation_matches_reduced_equation(shared_tmp):
    """Area mean of c(t) within 1e-3 of Eq. 18 over stretch (a = 5) and relaxation; det M constant; M SPD."""
    out = shared_tmp / "stretch"
    run_raw(stretch_scene(nx=4, dt=0.02, t_end=4.0), out)
    s = read_series(out)
    ref = stretch_c(s["t"], DEFAULTS, rate=1.0, ratio=5.0)
    assert s["t"][-1] == pytest.approx(4.0)
    assert np.max(np.abs(s["c"] - ref)) < 1e-3
    assert ref.max() > 1.2  # the run really went through a large elongation
    M0 = DEFAULTS["M0"]
    assert np.all(np.abs(s["det_M_min"] / M0**2 - 1) < 1e-9)
    assert np.all(np.abs(s["det_M_max"] / M0**2 - 1) < 1e-9)
    assert np.all(s["min_eig_M"] > 0)
    assert np.max(np.abs(s["theta"][1:])) < 1e-10  # elongated along x
    # the tissue length follows exp(int lambda dt): area is conserved and the stop time is hit
    assert np.allclose(s["area"], 1.0, rtol=1e-9)


def test_stretch_stress_difference(tmp_path):
    """sigma_xx - sigma_yy = 2 eta lam + 2 (1 - nu1) Gamma(c) sinh(c) (Eqs. 19-20 with sigma' parts)."""
    from epimech.physics.parameters import junction_strength

    out = tmp_path / "s"
    run_raw(stretch_scene(nx=2, dt=0.02, t_end=1.0, scheme="backward_euler"), out)  # sigma at t_{n+1}
    s = read_series(out)
    p = DEFAULTS
    for i in range(1, len(s["t"])):
        M = s["M"][i]
        M0 = math.sqrt(np.linalg.det(M))  # backward Euler lets det M drift by O(dt): use the actual one
        c = math.asinh(math.hypot(0.5 * (M[0, 0] - M[1, 1]), M[0, 1]) / M0)
        lam = s["grad_v"][i][0, 0]
        expect = 2 * p["eta"] * lam + 2 * (1 - p["nu1"]) * junction_strength(c, {**p, "M0": M0}) * math.sinh(c)
        sig = s["sigma"][i]
        assert sig[0, 0] - sig[1, 1] == pytest.approx(expect, rel=1e-8)
        assert abs(sig[1, 1]) < 1e-8  # top is traction-free
        assert lam == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("scheme,order", [("backward_euler", 1), ("bdf2", 2), ("midpoint", 2)])
def test_time_schemes_converge_at_their_order(tmp_path, scheme, order):
    """Error in c at t = 1.2 (during the stretch) halves by 2^order when dt halves."""
    errs = []
    for dt in (0.04, 0.02):
        out = tmp_path / f"{scheme}-{dt}"
        run_raw(stretch_scene(nx=1, dt=dt, t_end=1.2, scheme=scheme), out)
        s = read_series(out)
        errs.append(abs(s["c"][-1] - stretch_c(np.array([1.2]), DEFAULTS, 1.0, 5.0)[0]))
    rate = math.log2(errs[0] / errs[1])
    assert rate == pytest.approx(order, abs=0.25)


def test_compressible_isotropic_dilation_closed_form(tmp_path):
    """Compressible model, v = lam (x, y) imposed: M = M0 exp(2 lam t) I, det M = M0^2 exp(4 lam t)."""
    lam = 0.3
    raw = {
        "geometry": {"nx": 2, "ny": 2},
        "model": {"incompressible": False, "K": 10.0, "eta_bulk": 1.0},
        "boundary": [
            {"name": n, "type": "velocity", "value": [f"{lam} * x", f"{lam} * y"]}
            for n in ("left", "right", "bottom", "top")
        ],
        "time": {"t_end": 1.0, "dt": 0.02},
        "output": {"interval": 0},
    }
    run_raw(raw, tmp_path / "dil")
    s = read_series(tmp_path / "dil")
    M0 = DEFAULTS["M0"]
    expect = M0**2 * np.exp(4 * lam * s["t"])
    assert np.max(np.abs(s["det_M_max"] / expect - 1)) < 2e-4
    assert np.max(s["c"]) < 1e-10
    assert s["area"][-1] == pytest.approx(math.exp(2 * lam), rel=1e-3)


def test_traction_creep_reaches_maxwell_steady_state(tmp_path):
    """Right side pulled by a traction sigma0 (force per current length), top free: the uniform flow
    creeps to d_x v_x = sigma0 / (2 (eta + (1 - nu1)^2 eta1)) with Gamma(c) sinh(c) = (1 - nu1) eta1 d_x v_x
    (dc/dt = 0 in Eq. 18 and sigma_xx = sigma0, sigma_yy = 0)."""
    from scipy.optimize import brentq

    from epimech.physics.parameters import junction_strength

    sigma0 = 1.0
    raw = {
        "geometry": {"nx": 2, "ny": 2},
        "boundary": [
            {"name": "left", "type": "velocity", "value": [0.0, "free"]},
            {"name": "bottom", "type": "velocity", "value": ["free", 0.0]},
            {"name": "right", "type": "traction", "value": [sigma0, 0.0]},
        ],
        "time": {"t_end": 12.0, "dt": 0.1},
        "output": {"interval": 0},
    }
    run_raw(raw, tmp_path / "creep")
    s = read_series(tmp_path / "creep")
    p = DEFAULTS
    lam = sigma0 / (2 * (p["eta"] + (1 - p["nu1"]) ** 2 * p["eta1"]))
    c = brentq(lambda x: junction_strength(x, p) * math.sinh(x) - (1 - p["nu1"]) * p["eta1"] * lam, 0.0, 2.0)
    assert s["grad_v"][-1][0, 0] == pytest.approx(lam, rel=1e-5)
    assert s["c"][-1] == pytest.approx(c, rel=1e-5)
    assert s["sigma"][-1][0, 0] == pytest.approx(sigma0, rel=1e-9)
    assert abs(s["sigma"][-1][1, 1]) < 1e-9
