"""The adaptive step control: Milne's estimate against the classical constants and the exact local
error of polynomials, the controller on the stretch scene (breakpoint hit, restart, tolerance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from runs import read_series, run_raw, stretch_scene

from epimech.discretisation.forms.schemes import scheme as scheme_called
from epimech.discretisation.forms.schemes import weights
from epimech.run.stepping.adaptive import extrapolation_weights, predictor_error


def milne_ratio(scheme: str, h: float, past_steps: list[float], p: int) -> float:
    """C_C / (C_P - C_C) for a step h after the accepted steps ``past_steps`` (newest first)."""
    times = [-h]
    for s in past_steps:
        times.append(times[-1] - s)
    cc = scheme_called(scheme).corrector_error(h, past_steps[0])
    assert scheme_called(scheme).order == p
    cp = predictor_error(times[: p + 1][::-1], p)
    return cc / (cp - cc)


def test_constant_step_constants_are_the_classical_ones():
    """Backward Euler with a linear predictor: est = -(y_C - y_P)/3; BDF2 with a quadratic one:
    -2/11 (LTE -2/9 h^3 y''' against the predictor's h^3 y''')."""
    assert milne_ratio("backward_euler", 0.1, [0.1], 1) == pytest.approx(-1 / 3, rel=1e-12)
    assert milne_ratio("bdf2", 0.1, [0.1, 0.1], 2) == pytest.approx(-2 / 11, rel=1e-12)


@pytest.mark.parametrize("scheme,p", [("bdf2", 2), ("backward_euler", 1)])
def test_estimate_is_the_exact_local_error_of_a_polynomial(scheme, p):
    """For y of degree p + 1 the local error is exactly C h^(p+1) y^(p+1): the estimate must equal it,
    at unequal steps (y' = f(t), exact history)."""
    coef = [0.7, -1.3, 0.4, 2.1][: p + 2]  # y = sum c_k t^k, degree p + 1

    def y(t):
        return sum(c * t**k for k, c in enumerate(coef))

    def dy(t):
        return sum(k * c * t ** (k - 1) for k, c in enumerate(coef) if k)

    t1, h, past = 0.9, 0.11, [0.07, 0.13]
    tn = t1 - h
    hist = [tn, tn - past[0], tn - past[0] - past[1]][: p + 1]
    w = weights(scheme, h, past[0] if scheme == "bdf2" else None)
    ym = y(hist[1]) if scheme == "bdf2" else 0.0
    yc = (h * dy(t1) - w.a0 * y(tn) - w.am * ym) / w.a1
    lw = extrapolation_weights(hist, t1)
    yp = float(np.dot(lw, [y(s) for s in hist]))
    ratio = milne_ratio(scheme, h, past, p)
    assert ratio * (yc - yp) == pytest.approx(y(t1) - yc, rel=1e-9)
    assert abs(y(t1) - yc) > 1e-6


def test_adaptive_stretch_hits_the_breakpoint_and_meets_the_tolerance(tmp_path):
    """Adaptive BDF2 on the stretch scene: t_stop = ln 5 is a step end, the step after it restarts at
    time.dt, and 10x less tolerance gives a smaller error with more steps."""
    from epimech.analysis.closed_forms import stretch_c
    from epimech.physics.parameters import DEFAULTS

    res = {}
    for tol in (1e-3, 1e-4):
        raw = stretch_scene(nx=1, dt=0.001, t_end=2.5, scheme="bdf2")
        raw["time"].update({"adaptive": True, "tolerance": tol})
        run_raw(raw, tmp_path / f"a{tol}")
        s = read_series(tmp_path / f"a{tol}")
        t, dt = s["t"], s["dt"]
        k = int(np.argmin(np.abs(t - math.log(5.0))))
        assert t[k] == pytest.approx(math.log(5.0), abs=1e-12)
        assert dt[k + 1] == pytest.approx(0.001, rel=1e-12)
        assert dt.max() > 0.02  # it did adapt
        res[tol] = (float(np.max(np.abs(s["c"] - stretch_c(t, DEFAULTS, 1.0, 5.0)))), len(t))
    (e3, n3), (e4, n4) = res[1e-3], res[1e-4]
    assert e4 < e3 / 2.5 and n4 > n3


def test_restart_with_a_kept_jacobian_agrees_to_the_newton_tolerance(tmp_path):
    """A kept Jacobian is not checkpointed: a restart begins with a fresh one, so the continued run
    follows other Newton iterates than the uninterrupted one, and agrees with it to the Newton
    tolerance (rtol 1e-10), not bitwise."""
    from epimech.run.runner import restart_run

    raw = {
        "geometry": {"nx": 2, "ny": 2},
        "loading": {"type": "stretch", "rate": 1.0, "ratio": 5.0},
        "time": {"t_end": 0.2, "dt": 0.05, "scheme": "bdf2"},
        "output": {"interval": 0, "checkpoint_interval": 0},
    }
    run_raw(raw, tmp_path / "a")
    restart_run(tmp_path / "a", ["time.t_end=0.4"], progress=False)
    run_raw({**raw, "time": {**raw["time"], "t_end": 0.4}}, tmp_path / "ref")
    a, ref = read_series(tmp_path / "a"), read_series(tmp_path / "ref")
    assert np.allclose(a["t"], ref["t"], rtol=0, atol=1e-14)
    assert np.max(np.abs(a["M"] - ref["M"])) < 1e-9
    assert np.max(np.abs(a["c"] - ref["c"])) < 1e-8
