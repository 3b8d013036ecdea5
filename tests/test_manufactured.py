"""Manufactured solutions for the full (v, p, M) system: spatial rates and time orders (coarse, CI).

Every active coupling is on (zetaQ, betaQ, zeta2, beta2 with dmu; nu1, eta1, the euler2 energy),
the sources are derived from the same UFL model the solver assembles (epimech.analysis.manufactured).
The fine versions are benchmarks/mms_convergence.py.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest

from epimech.analysis import manufactured as mms

pytestmark = pytest.mark.convergence


def rates(errors: list[dict[str, float]], field: str) -> list[float]:
    return [math.log2(a[field] / b[field]) for a, b in pairwise(errors)]


def test_spatial_rates_lagrangian():
    """h -> h/2 on a vortex on a moving, stretching domain: v (P2) ~ h^3, p (P1) ~ h^2, M (P1) ~ h^2.

    dt = 0.025 with the implicit midpoint rule over 4 steps: the time error (~1e-7, measured with
    AffineSolution) is far below the spatial one at 16 x 16.
    """
    errs = [mms.run(nx, 0.025, 0.1, "midpoint").errors for nx in (4, 8, 16)]
    rv, rp, rM = rates(errs, "v"), rates(errs, "p"), rates(errs, "M")
    assert min(rv) > 2.8 and rv[-1] < 3.3, rv
    assert min(rp) > 2.0, rp
    assert min(rM) > 1.9 and rM[-1] < 2.2, rM
    assert errs[-1]["v"] < 1e-4 and errs[-1]["M"] < 5e-4


def test_affine_solution_error_is_temporal():
    """The affine flow with uniform M lies in the FE spaces, so its error is the time discretisation's:
    it hardly depends on the mesh (the flow the time error of M induces through the traction boundary
    is not affine, which the v, p errors see at the 10 % level), while dt/2 halves it (backward Euler)."""
    a = mms.run(2, 0.1, 0.3, "backward_euler", exact=mms.AffineSolution()).errors
    b = mms.run(4, 0.1, 0.3, "backward_euler", exact=mms.AffineSolution()).errors
    c = mms.run(2, 0.05, 0.3, "backward_euler", exact=mms.AffineSolution()).errors
    assert b["M"] == pytest.approx(a["M"], rel=2e-3)
    for k in ("v", "p"):
        assert b[k] == pytest.approx(a[k], rel=0.15), k
    for k in ("v", "p", "M"):
        assert a[k] / c[k] > 1.7, k


@pytest.mark.mpi
@pytest.mark.parametrize("scheme,order", [("backward_euler", 1), ("bdf2", 2), ("midpoint", 2)])
def test_time_orders(scheme, order):
    """dt -> dt/2 on the affine solution (spatially exact): errors of M, v, p fall by 2^order."""
    errs = [mms.run(2, dt, 0.8, scheme, exact=mms.AffineSolution()).errors for dt in (0.1, 0.05, 0.025)]
    for field in ("M", "v", "p"):
        r = rates(errs, field)
        assert r[-1] == pytest.approx(order, abs=0.2), (field, r)


@pytest.mark.mpi
def test_adaptive_bdf2_meets_tolerance_and_gains_over_fixed_steps():
    """Adaptive BDF2 on the affine solution: error falls with the tolerance, steps grow like tol^(-1/3),
    and at equal error it takes fewer steps than fixed-step BDF2 at its coarsest accurate dt."""
    runs = {
        tol: mms.run(2, 0.005, 0.8, "bdf2", adaptive=True, tolerance=tol, exact=mms.AffineSolution())
        for tol in (1e-3, 1e-5)
    }
    e3, e5 = runs[1e-3].errors["M"], runs[1e-5].errors["M"]
    assert e5 < e3 / 5  # ~ tol^(2/3): 100x in tol, ~20x in error
    n3, n5 = runs[1e-3].steps, runs[1e-5].steps
    assert 2.5 < n5 / n3 < 8  # ~ tol^(-1/3) = 4.6 (plus the fixed start-up steps)
    fixed = mms.run(2, 0.8 / n5, 0.8, "bdf2", exact=mms.AffineSolution()).errors["M"]
    assert e5 < 3 * fixed  # as accurate as fixed steps of the same number


@pytest.mark.skipif(
    not mms.frame_available("eulerian"), reason="discretisation.frame = 'eulerian' is not on this branch yet (issue 3)"
)
def test_spatial_rates_eulerian():
    """The same on a fixed mesh (tangential vortex, v.n = 0): v ~ h^3, p ~ h^2; M (P1, SUPG) ~ h^2."""
    errs = [mms.run(nx, 0.025, 0.1, "midpoint", frame="eulerian").errors for nx in (4, 8, 16)]
    assert min(rates(errs, "v")) > 2.8
    assert min(rates(errs, "p")) > 1.95
    assert min(rates(errs, "M")) > 1.9


def test_spatial_rates_taylor_hood_p3_p2():
    """discretisation.v_degree = 3 (P3-P2 Taylor-Hood) on the fixed mesh: v ~ h^4, p ~ h^3 and M in P2
    better than second order (what is left is the SUPG advection with tau capped by dt/2)."""
    errs = [mms.run(nx, 0.0125, 0.1, "midpoint", M_degree=2, frame="eulerian", v_degree=3).errors for nx in (4, 8, 16)]
    assert min(rates(errs, "v")) > 3.8
    assert min(rates(errs, "p")) > 2.9
    assert min(rates(errs, "M")) > 2.4  # (v P2: 1.8-2.0, limited by grad v)


def test_sources_match_finite_differences_of_the_exact_fields():
    """b = -div sigma and S = dM/dt + (v.grad) M - f(M, L) against central differences of the exact
    v, M, p and of the model's stress evaluated pointwise: an independent check of the symbolic sources
    (nested ufl.diff through the elastic stress, the variables x_e and t_e)."""
    from epimech.discretisation.pointwise import PointwiseExpression
    from epimech.physics.model import TissueModel
    from epimech.physics.parameters import DEFAULTS
    from epimech.physics.tensors import direction, signal_tensor

    m = mms.MODEL
    values = {**DEFAULTS, **{k: v for k, v in m.items() if k in DEFAULTS}}
    ex = mms.VortexSolution()

    def build(k):
        model = TissueModel.from_values(
            values,
            lambda name, v: v,
            energy=m["energy"],
            incompressible=True,
            Q=signal_tensor(direction(mms.SIGNAL_PHI)),
        )  # numbers as literals
        x, t = k["x"], k["t"]
        fl = model.fluxes(k["L"], ex.shape(x, t))
        src = mms.sources(model, ex)
        return {
            "v": ex.velocity(x, t),
            "M": ex.shape(x, t),
            "sigma": fl.stress(ex.pressure(x, t)),
            "f": model.shape_rate(k["L"], ex.shape(x, t)),
            "b": src.force(x, t),
            "S": src.shape(x, t),
        }

    ev = PointwiseExpression(build, {"x": (2,), "t": (), "L": (2, 2)})
    h = 1e-3
    steps = [(-2, 1 / 12), (-1, -2 / 3), (1, 2 / 3), (2, -1 / 12)]  # 4th-order central difference

    def d(f, x, t, j):  # d f / d x_j (j < 2) or d f / d t (j = 2)
        out = 0.0
        for s, w in steps:
            xs, ts = x.copy(), t
            if j < 2:
                xs[j] += s * h
            else:
                ts += s * h
            out = out + w * f(xs, ts) / h
        return out

    def grad_v(x, t):
        return np.column_stack([d(lambda y, s: ev(x=y, t=s, L=np.zeros((2, 2)))["v"], x, t, j) for j in range(2)])

    def sigma(x, t):
        return ev(x=x, t=t, L=grad_v(x, t))["sigma"]

    rng = np.random.default_rng(5)
    for _ in range(3):
        x, t = rng.uniform(0.1, 0.9, 2), float(rng.uniform(0.1, 1.0))
        out = ev(x=x, t=t, L=grad_v(x, t))
        div = sum(d(sigma, x, t, j)[:, j] for j in range(2))
        assert np.abs(out["b"]).max() > 1e-2  # a real source
        assert np.allclose(out["b"], -div, rtol=0, atol=1e-8)
        M = lambda y, s: ev(x=y, t=s, L=np.zeros((2, 2)))["M"]  # noqa: E731
        rate = d(M, x, t, 2) + sum(out["v"][j] * d(M, x, t, j) for j in range(2))
        assert np.allclose(out["S"], rate - out["f"], rtol=0, atol=1e-8)


@pytest.mark.mpi
def test_fieldsplit_agrees_with_mumps_and_its_iterations_stay_flat():
    """GMRES + Schur fieldsplit (AMG on v) gives the MUMPS solution to the Newton tolerance, and its
    Krylov iterations per Newton iteration hardly grow from h to h/2."""
    per_newton = []
    for nx in (8, 16):
        lu = mms.run(nx, 0.05, 0.1, "bdf2")
        fs = mms.run(nx, 0.05, 0.1, "bdf2", linear="fieldsplit")
        for k in ("v", "p", "M"):
            assert fs.errors[k] == pytest.approx(lu.errors[k], rel=1e-6), k
        per_newton.append(fs.linear_iterations / fs.newton_iterations)
    assert per_newton[1] < 1.3 * per_newton[0], per_newton


def test_jacobian_reuse_keeps_the_solution_and_saves_assemblies():
    """Modified Newton (kept factorisation) converges to the exact-Newton solution within the Newton
    tolerance, with a fraction of the Jacobian assemblies."""
    fresh = mms.run(8, 0.025, 0.1, "midpoint", reuse_jacobian=False)
    kept = mms.run(8, 0.025, 0.1, "midpoint", reuse_jacobian=True)
    for k in ("v", "p", "M"):
        assert kept.errors[k] == pytest.approx(fresh.errors[k], rel=1e-7), k
    assert fresh.info["jacobian_assemblies"] == fresh.newton_iterations
    assert kept.info["jacobian_assemblies"] <= fresh.info["jacobian_assemblies"] / 2
