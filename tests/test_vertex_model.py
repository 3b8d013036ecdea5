"""Vertex model (Eq. 3): gradient, equilibrium under applied stress, macro vs micro stress (Fig. 2, S2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from epimech.vertex.coarse_graining import MacroscopicStress, compare_stress, microscopic_stress
from epimech.vertex.relaxation import Enthalpy, TanglingError, load, relax
from epimech.vertex.validation import gamma_grid
from epimech.vertex.vertex_model import VertexEnergy, VertexParameters
from epimech.vertex.voronoi import hexagonal_tiling, lloyd_voronoi

PARAMS = VertexParameters(K=10.0, A0=1.0, gamma0=0.3, kappa0=0.4)


@pytest.fixture(scope="module")
def voronoi64():
    return lloyd_voronoi(64, seed=3, iterations=200)


@pytest.fixture(scope="module")
def macro():
    return MacroscopicStress()


def test_energy_of_regular_hexagons_by_hand():
    s = 0.7
    t = hexagonal_tiling(4, 6, s)
    A, L = 1.5 * math.sqrt(3.0) * s * s, 6.0 * s
    # per cell: area term, gamma0 on its 3 own edges (6 edges, each shared by 2 cells), kappa0 L^2 / 2
    per_cell = 0.5 * PARAMS.K * (A - PARAMS.A0) ** 2 + PARAMS.gamma0 * 3 * s + 0.5 * PARAMS.kappa0 * L * L
    assert VertexEnergy(t.topology, PARAMS).energy(t) == pytest.approx(24 * per_cell, rel=1e-13)


def test_gradient_matches_finite_differences(voronoi64):
    t = voronoi64
    rng = np.random.default_rng(0)
    x = t.vertices + 0.05 * rng.standard_normal(t.vertices.shape)
    H = t.box @ np.array([[1.03, 0.04], [0.02, 0.97]])
    e = VertexEnergy(t.topology, VertexParameters(K=10.0, A0=1.0, gamma0=-0.7, kappa0=0.3))
    _, gv, gh = e.energy_and_gradient(x, H)
    h = 1e-6
    fd = np.zeros_like(x)
    for i in range(x.shape[0]):
        for j in range(2):
            xp, xm = x.copy(), x.copy()
            xp[i, j] += h
            xm[i, j] -= h
            fd[i, j] = (e.energy_and_gradient(xp, H)[0] - e.energy_and_gradient(xm, H)[0]) / (2 * h)
    np.testing.assert_allclose(gv, fd, atol=2e-6 * np.max(np.abs(fd)))
    fdh = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            Hp, Hm = H.copy(), H.copy()
            Hp[i, j] += h
            Hm[i, j] -= h
            fdh[i, j] = (e.energy_and_gradient(x, Hp)[0] - e.energy_and_gradient(x, Hm)[0]) / (2 * h)
    np.testing.assert_allclose(gh, fdh, rtol=1e-6, atol=1e-6 * np.max(np.abs(fdh)))


def test_enthalpy_gradient_matches_finite_differences(voronoi64):
    t = voronoi64
    load_ = np.array([[0.3, 0.1], [0.0, -0.2]])
    G = Enthalpy(VertexEnergy(t.topology, PARAMS), t, load_)
    rng = np.random.default_rng(1)
    z = G.initial(t) + 0.02 * rng.standard_normal(len(G.initial(t)))
    _, grad = G(z)
    for _ in range(5):
        d = rng.standard_normal(len(z))
        h = 1e-6
        fd = (G(z + h * d)[0] - G(z - h * d)[0]) / (2 * h)
        assert np.dot(grad, d) == pytest.approx(fd, rel=1e-6, abs=1e-7 * np.linalg.norm(grad))
    box = G.state(z)[1]  # the box part: -B : H is linear in H, checked with the box entries alone
    assert box[1, 0] == 0.0


def hexagon_equilibrium_area(p: VertexParameters) -> float:
    """Regular hexagons at zero stress: K (A - A0) + T L / (4 A) = 0, L = sqrt(8 sqrt 3 A), T = gamma0 + 2 kappa0 L."""

    def total(A):
        L = math.sqrt(8.0 * math.sqrt(3.0) * A)
        return p.K * (A - p.A0) + (p.gamma0 + 2.0 * p.kappa0 * L) * L / (4.0 * A)

    return brentq(total, 0.2 * p.A0, p.A0)  # the larger root; the smaller one is the collapsed state


def test_relaxed_regular_hexagons_reach_the_analytic_area():
    side = math.sqrt(2.0 / (3.0 * math.sqrt(3.0)))  # area 1
    eq = relax(hexagonal_tiling(6, 6, side), PARAMS)
    areas = eq.tiling.total_area() / eq.tiling.n_faces
    assert areas == pytest.approx(hexagon_equilibrium_area(PARAMS), rel=1e-7)


@pytest.mark.parametrize("sigma_ex", [np.zeros((2, 2)), np.diag([0.04, 0.0]), np.array([[0.03, 0.01], [0.01, -0.02]])])
def test_batchelor_stress_equals_the_applied_stress(voronoi64, sigma_ex):
    p = VertexParameters.reduced(0.05, 0.04)
    eq = load(voronoi64, p, [0.5 * sigma_ex, sigma_ex])[-1]
    micro = microscopic_stress(eq.tiling, p)
    np.testing.assert_allclose(micro.total, sigma_ex, atol=2e-6)
    assert eq.max_force < 1e-4
    if np.any(sigma_ex):  # the load did something: the tissue is stretched along x
        lx, ly = eq.tiling.box[0, 0], eq.tiling.box[1, 1]
        assert lx / ly > 1.0 + 1e-3


HEX_SIDE = math.sqrt(2.0 / (3.0 * math.sqrt(3.0)))  # regular hexagons of area 1


@pytest.mark.parametrize("tiling, tol_p, tol_t", [("hexagonal", 0.008, 0.002), ("voronoi", 0.03, 0.005)])
def test_macro_and_micro_agree_at_small_aspect_ratio_and_diverge_as_cells_elongate(
    voronoi64, macro, tiling, tol_p, tol_t
):
    """Load sigma_xx^ex = 0 -> 0.04 just above the rigidity threshold, where cells elongate most (Fig. 2b, S2).

    Stated tolerance (docs/vertex-model.md), in units of K A0, at aspect ratio < 1.05:
    |P^ce_macro - P^ce_micro| < 0.008 (hexagonal) / 0.03 (Voronoi), |sigma^T_macro - sigma^T_micro| < 0.002 / 0.005.
    The P^ce disagreement grows with the aspect ratio; sigma^T stays within its tolerance.
    """
    t = hexagonal_tiling(8, 8, HEX_SIDE) if tiling == "hexagonal" else voronoi64
    kb = 0.04
    p = VertexParameters.reduced(float(gamma_grid(kb, 3)[0]), kb)
    path = load(t, p, [np.diag([s, 0.0]) for s in (0.0, 0.01, 0.02, 0.03, 0.04)])
    cs = [compare_stress(eq.tiling, p, macro) for eq in path]
    ar = np.array([c.aspect_ratio for c in cs])
    dp = np.array([abs(c.macroscopic.P_ce - c.microscopic.P_ce) for c in cs]) / p.K
    dt = np.array([np.max(np.abs(c.macroscopic.tension - c.microscopic.tension)) for c in cs]) / p.K
    dtot = np.array([np.max(np.abs(c.macroscopic.total - c.microscopic.total)) for c in cs]) / p.K
    assert ar[0] < 1.05 and ar[-1] > 1.25 and np.all(np.diff(ar) > 0)
    assert dp[0] < tol_p and dt[0] < tol_t
    assert np.all(np.diff(dp) > 0) and dp[-1] > 1.1 * dp[0]
    assert np.all(np.diff(dtot) > 0)
    assert np.all(dt < tol_t)


def test_stiff_tissue_agrees_better(voronoi64, macro):
    """Far from the threshold (gamma0 / K A0^1.5 = 0.2) cells are rounder and P^ce agrees within 0.01 K A0."""
    stiff = VertexParameters.reduced(0.2, 0.04)
    c = compare_stress(relax(voronoi64, stiff).tiling, stiff, macro)
    assert abs(c.macroscopic.P_ce - c.microscopic.P_ce) / stiff.K < 0.01
    assert np.max(np.abs(c.macroscopic.tension - c.microscopic.tension)) / stiff.K < 0.005


def test_floppy_tissue_tangles_with_a_clear_error(voronoi64):
    p = VertexParameters.reduced(-0.6, 0.04)  # far below the rigidity threshold: edges buckle
    with pytest.raises(TanglingError, match=r"tangled under .*gamma0=-6.0.*: face \d+ is") as info:
        load(voronoi64, p, [np.zeros((2, 2)), np.diag([0.01, 0.0])])
    assert info.value.completed == []


def test_bad_applied_stress_is_rejected(voronoi64):
    with pytest.raises(ValueError, match="symmetric"):
        relax(voronoi64, PARAMS, np.array([[0.0, 0.1], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="kappa0"):
        VertexParameters(kappa0=-1.0)


def test_demo_quick_run_writes_figure_and_data(tmp_path):
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "demos" / "fig2ab_vertex_stress.py"
    spec = importlib.util.spec_from_file_location("fig2ab_vertex_stress", path)
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    files = demo.main([], out=tmp_path, quick=True)
    names = sorted(f.name for f in files)
    assert names == ["fig2ab_vertex_stress.csv", "fig2ab_vertex_stress.json", "fig2ab_vertex_stress.png"]
    assert all(f.parent == tmp_path for f in files)
    png = tmp_path / "fig2ab_vertex_stress.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 300_000
    records = json.loads((tmp_path / "fig2ab_vertex_stress.json").read_text())["records"]
    assert {r["sigma_xx"] for r in records} == {0.0, 0.04} and all(r["status"] == "ok" for r in records)


def test_free_patch_relaxes_to_zero_mean_stress():
    """A force-free patch (no box) at equilibrium has zero Batchelor stress, boundary edges counted once."""
    from epimech.vertex.tiling import PolygonTiling

    v = np.array([[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]], dtype=float)
    t = PolygonTiling.from_faces(v, [[0, 1, 4, 5], [1, 2, 3, 4]])
    p = VertexParameters(K=10.0, A0=1.0, gamma0=0.5, kappa0=0.1)
    eq = relax(t, p)
    micro = microscopic_stress(eq.tiling, p)
    assert micro.P_ce > 0.1  # the cells are compressed by their junction tension ...
    np.testing.assert_allclose(micro.total, 0.0, atol=1e-6)  # ... which balances it exactly
    with pytest.raises(ValueError, match="periodic"):
        relax(t, p, np.diag([0.01, 0.0]))
