"""Mechanical equilibrium of the vertex model under an applied stress (SI Sec. A.2).

Periodic tissue, box H = F H_ref with F = [[e^a, b], [0, e^d]] (rotations excluded), vertices
x_v = F X_v. A constant applied Cauchy stress sigma_ex is not conservative under finite
deformation: its work increment dW = A sigma_ex : (dH H^-1) (A = det H) is not an exact
differential (for H = diag(Lx, Ly), sigma_ex = diag(s, 0): dW = s Ly dLx, and d(s Ly)/dLy != 0).
So no enthalpy E - W(H) has the required stationary points. Instead we use a dead load that is
updated to the current box:

1. B = det(H_k) sigma_ex H_k^-T, the force conjugate to H that sigma_ex exerts on the box H_k;
2. minimise G(X, F) = E(X, F) - B : H (L-BFGS, analytic gradient) -> H_{k+1};
3. repeat until the tissue stress sigma = (1/det H) (dE/dH) H^T equals sigma_ex.

Why it is right: at fixed reduced coordinates, dE = A sigma : (dH H^-1) with sigma the virial
(Batchelor) stress, so dE/dH = A sigma H^-T, and stationarity of G in the three free entries
(00, 01, 11) of H gives A sigma H^-T = B on those entries. With H^-T lower triangular and
sigma, sigma_ex symmetric, that forces sigma = sigma_ex once H_{k+1} = H_k. The fixed point
contracts at the rate |sigma_ex| / (tissue modulus); :func:`relax` stops when the stress is within
``stress_tol`` of sigma_ex, or fails after ``max_rounds`` (the rounds taken: docs/vertex-model.md).
For sigma_ex = 0, B = 0 and one minimisation of E over vertices and box suffices.

Quasi-static loading (:func:`load`) applies a sequence of stresses, each from the last
equilibrium. There are no T1 transitions; the tiling is checked after every step
(:class:`TanglingError`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from epimech.vertex.tiling import PolygonTiling, TilingError, check_polygons, corner_positions
from epimech.vertex.vertex_model import VertexEnergy, VertexParameters


class _LoadingFailure(RuntimeError):
    """A failed relaxation; under :func:`load`, ``completed`` holds the equilibria reached before it."""

    def __init__(self, *args: object) -> None:
        super().__init__(*args)
        self.completed: list[Equilibrium] = []


class TanglingError(_LoadingFailure):
    """The tiling folded during relaxation (a face inverted or self-intersecting)."""


class RelaxationError(_LoadingFailure):
    """The energy minimisation did not reach mechanical equilibrium."""


@dataclass(frozen=True)
class Equilibrium:
    """A relaxed tiling, its virial stress and how it was reached."""

    tiling: PolygonTiling
    params: VertexParameters
    sigma_ex: np.ndarray
    stress: np.ndarray
    max_force: float
    iterations: int
    rounds: int

    @property
    def stress_residual(self) -> float:
        return float(np.max(np.abs(self.stress - self.sigma_ex)))


class Enthalpy:
    """G(z) = E - B : H as a function of the scaled unknowns z = [X / l, sqrt(N) (a, b, d)].

    The scalings make the Hessian blocks of the vertices (~ K A0^2 per vertex) and of the box
    (~ N A modulus / N) comparable, which L-BFGS needs to converge in a few hundred steps.
    """

    def __init__(self, energy: VertexEnergy, tiling: PolygonTiling, load: np.ndarray | None = None) -> None:
        self.energy = energy
        self.topology = tiling.topology
        self.periodic = tiling.box is not None
        self.box_ref = np.eye(2) if tiling.box is None else tiling.box  # (unused without a box)
        n = tiling.n_faces
        self.length = math.sqrt(abs(tiling.total_area()) / n)
        self.box_scale = math.sqrt(n)
        self.load = np.zeros((2, 2)) if load is None else np.asarray(load, dtype=float)
        if self.periodic:
            if abs(self.box_ref[1, 0]) > 0.0:
                raise ValueError(f"the periodic box must be upper triangular (H[1, 0] = 0), got {self.box_ref!r}")
            self.offsets = self.topology.shift @ self.box_ref.T  # H_ref n_s

    def initial(self, tiling: PolygonTiling) -> np.ndarray:
        z = tiling.vertices.ravel() / self.length
        return np.concatenate([z, np.zeros(3)]) if self.periodic else z

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X (V, 2), F (2, 2)) from z."""
        nv = 2 * self.topology.n_vertices
        X = z[:nv].reshape(-1, 2) * self.length
        if not self.periodic:
            return X, np.eye(2)
        a, b, d = z[nv:] / self.box_scale
        return X, np.array([[math.exp(a), b], [0.0, math.exp(d)]])

    def state(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(vertex positions x_v = F X_v, box H = F H_ref or None)."""
        X, F = self.unpack(z)
        return X @ F.T, (F @ self.box_ref if self.periodic else None)

    def __call__(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        t = self.topology
        X, F = self.unpack(z)
        P = X[t.vertex] + self.offsets if self.periodic else X[t.vertex]
        e, g = self.energy.corner_gradient(P @ F.T)
        gv = np.zeros((t.n_vertices, 2))
        np.add.at(gv, t.vertex, g)
        grad = (gv @ F).ravel() * self.length
        if not self.periodic:
            return e, grad
        H = F @ self.box_ref
        D = g.T @ P - self.load @ self.box_ref.T  # dG/dF
        gb = np.array([D[0, 0] * F[0, 0], D[0, 1], D[1, 1] * F[1, 1]]) / self.box_scale
        return e - float(np.sum(self.load * H)), np.concatenate([grad, gb])


def _minimise(objective: Enthalpy, z0: np.ndarray, gtol: float, floor: float, max_iter: int) -> tuple[np.ndarray, int]:
    res = minimize(
        objective,
        z0,
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": max_iter, "maxfun": 2 * max_iter, "gtol": gtol, "ftol": 1e-16, "maxcor": 30},
    )
    g = np.max(np.abs(res.jac))
    # the line search stops ("ABNORMAL") once the energy decrease of a step falls below the
    # round-off of E (~1e-16 |E|, |E| ~ N), i.e. near |grad| ~ 1e-7..1e-6: accept that stop
    # when the gradient is below ``floor``; the stress criterion of relax() decides the rest
    if not np.all(np.isfinite(res.x)) or (not res.success and g > max(floor, gtol)):
        raise RelaxationError(
            f"L-BFGS did not converge: {res.message} (max gradient {g:.3g}, gtol {gtol:.3g}, {res.nit} iterations)"
        )
    return res.x, int(res.nit)


def relax(
    tiling: PolygonTiling,
    params: VertexParameters,
    sigma_ex: np.ndarray | None = None,
    *,
    gtol: float = 1e-8,
    floor: float = 1e-5,
    stress_tol: float = 1e-6,
    max_rounds: int = 20,
    max_iter: int = 50000,
) -> Equilibrium:
    """Mechanical equilibrium of ``tiling`` under the applied stress ``sigma_ex`` (2x2, default 0).

    Converged when the applied stress is reached within ``stress_tol`` and L-BFGS stopped with
    a scaled gradient below ``gtol`` (or, at the round-off of the energy, below ``floor``).
    Free-boundary tilings (no box) take no applied stress. Raises :class:`TanglingError` if a
    face inverts or self-intersects, :class:`RelaxationError` if L-BFGS fails.
    """
    sig = np.zeros((2, 2)) if sigma_ex is None else np.asarray(sigma_ex, dtype=float)
    if sig.shape != (2, 2) or not np.allclose(sig, sig.T, rtol=0.0, atol=1e-15) or not np.all(np.isfinite(sig)):
        raise ValueError(f"sigma_ex must be a finite symmetric 2x2 array, got {sigma_ex!r}")
    if tiling.box is None and np.any(sig != 0.0):
        raise ValueError("an applied stress needs a periodic tiling (a free boundary carries no load here)")
    energy = VertexEnergy(tiling.topology, params)
    current, iterations, rounds = tiling, 0, 0
    while True:
        H = current.box
        load = None if H is None else np.linalg.det(H) * sig @ np.linalg.inv(H).T
        objective = Enthalpy(energy, current, load)
        z, nit = _minimise(objective, objective.initial(current), gtol, floor, max_iter)
        iterations += nit
        rounds += 1
        x, box = objective.state(z)
        current = current.moved(x, box)
        p = corner_positions(x, current.topology, box)
        try:
            check_polygons(p, current.topology)
        except TilingError as e:
            raise TanglingError(f"the tiling tangled under {params}, sigma_ex = {sig.tolist()}: {e}") from e
        stress = energy.virial_stress(p, abs(current.total_area()))
        done = H is None or not np.any(sig) or np.max(np.abs(stress - sig)) <= stress_tol
        if done or rounds >= max_rounds:
            break
    _, gv, _ = energy.energy_and_gradient(x, box)
    if not done:
        raise RelaxationError(
            f"applied stress not reached after {rounds} rounds: |sigma - sigma_ex| = {np.max(np.abs(stress - sig)):.3g}"
        )
    return Equilibrium(current, params, sig, stress, float(np.max(np.linalg.norm(gv, axis=1))), iterations, rounds)


def load(
    tiling: PolygonTiling, params: VertexParameters, stresses: Sequence[np.ndarray], **options: Any
) -> list[Equilibrium]:
    """Quasi-static loading: the equilibria under each applied stress in turn, each from the last.

    ``options`` are the keyword options of :func:`relax`. On a :class:`TanglingError` or
    :class:`RelaxationError` the exception carries the equilibria reached before it as ``completed``.
    """
    out: list[Equilibrium] = []
    current = tiling
    for sig in stresses:
        try:
            eq = relax(current, params, sig, **options)
        except _LoadingFailure as e:
            e.completed = out
            raise
        out.append(eq)
        current = eq.tiling
    return out
