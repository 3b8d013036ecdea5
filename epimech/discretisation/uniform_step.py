"""The compiled uniform step of a scene: residual, Jacobian and diagnostics of one implicit step of a
uniform field, which :class:`epimech.run.uniform.batch.UniformBatch` solves for one or many points.

For a uniform state the force balance (Eq. 17) holds identically, and what is left is the shape
equation (Eq. 2) with the loading's constraints on the velocity gradient L and the stress sigma
(:class:`epimech.scene.loadings.UniformConstraints`). One implicit step, with the same time scheme
as the finite-element run (:mod:`epimech.discretisation.forms.schemes`), solves for u = (M1, L, p):

    (a1 M1 + a0 M_n + am M_nm1) / dt - f(M_e, L) = 0      (3 components, f from Eq. 2)
    C_k : L = l_k(t_e),   C_k : sigma(L, M_e, p) = s_k(t_e)  (the loading's 4 constraints)
    tr L = 0                                              (incompressible model only)

The residual is built from the same :class:`epimech.physics.model.TissueModel` as the FE forms, compiled
once by :class:`epimech.discretisation.pointwise.PointwiseExpression`, and its Jacobian is ``ufl.diff`` of it:
no formula is written twice.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from types import SimpleNamespace
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.discretisation.boundaries import MeshLoading as Loading
from epimech.discretisation.diagnostics import positive_definite_rows
from epimech.discretisation.forms.schemes import evaluation_state
from epimech.discretisation.forms.shape_equation import shape_equation
from epimech.discretisation.pointwise import PointwiseExpression
from epimech.errors import EpimechError
from epimech.physics.model import TissueModel
from epimech.physics.parameters import PARAMETER_NAMES, is_active
from epimech.physics.tensors import (
    components_from_symmetric,
    ddot,
    direction,
    elongation_tensor,
    signal_tensor,
    symmetric_from_components,
)
from epimech.scene import ModelConfig, Scene, SignalConfig
from epimech.scene.expressions import to_ufl
from epimech.scene.loadings import Loading as LoadingSpec

import ufl


class UniformStepError(EpimechError, ValueError):
    """A scene that has no uniform run (a loading without a uniform solution, a field coefficient)."""


SCHEME_INPUTS = ("a1", "a0", "am", "alpha")
MAX_NEWTON = 30


class UniformProblem:
    """The compiled residual, Jacobian and step diagnostics of one uniform step of a scene."""

    def __init__(self, *, model: ModelConfig, signal: SignalConfig, loading: Loading | LoadingSpec, kind: str) -> None:
        """``loading``: the scene's loading (of type ``kind``), on a mesh or as the scene layer's spec
        (only its uniform constraints and the names of its constants are used)."""
        hom = loading.uniform
        if hom is None:
            raise UniformStepError(
                f"solver.kind = 'uniform' needs a loading with a uniform solution; "
                f"loading.type = {kind!r} has none (known: stretch, contraction_elongation, "
                "shear)"
            )
        self.incompressible = bool(model.incompressible)
        self.n = 8 if self.incompressible else 7
        self.loading_names = sorted(loading.constants)
        self.values, self.phi = scene_numbers(model, signal)
        inputs: dict[str, tuple[int, ...]] = {"u": (self.n,), "M_n": (3,), "M_nm1": (3,), "dt": (), "t": (), "phi": ()}
        inputs |= {k: () for k in SCHEME_INPUTS}
        inputs |= {f"model_{k}": () for k in PARAMETER_NAMES}
        inputs |= {f"loading_{k}": () for k in self.loading_names}
        info: dict[str, Any] = {}

        def build(C: Mapping[str, Any], part: str) -> dict[str, Any]:
            Q = signal_tensor(direction(C["phi"]))
            tissue = TissueModel.from_values(
                self.values,
                lambda name, v: C[f"model_{name}"],
                energy=model.energy,
                hexagon_factor=model.hexagon_factor,
                incompressible=self.incompressible,
                Q=Q,
            )
            info["active"] = tissue.info["active"]
            u = ufl.variable(C["u"])
            M1 = symmetric_from_components(ufl.as_vector([u[0], u[1], u[2]]))
            L = ufl.as_matrix([[u[3], u[4]], [u[5], u[6]]])
            p = u[7] if self.incompressible else None
            M_n, M_nm1 = symmetric_from_components(C["M_n"]), symmetric_from_components(C["M_nm1"])
            w = SimpleNamespace(**{k: C[k] for k in SCHEME_INPUTS})
            M_e = evaluation_state(w, M1, M_n)
            fl = tissue.fluxes(L, M_e)
            sigma = tissue.stress(L, M_e, p)
            shape = components_from_symmetric(shape_equation(w, M1, M_n, M_nm1, C["dt"], L, fl.Dr))
            ns = {"t": C["t"], **{k: C[f"loading_{k}"] for k in self.loading_names}}
            rows = [shape[i] for i in range(3)]
            rows += [ddot(ufl.as_matrix(Cm), L) - to_ufl(val, ns, "loading constraint") for Cm, val in hom.velocity]
            rows += [ddot(ufl.as_matrix(Cm), sigma) - to_ufl(val, ns, "loading constraint") for Cm, val in hom.stress]
            if self.incompressible:
                rows.append(ufl.tr(L))
            R = ufl.as_vector(rows)
            if part == "newton":  # one packed expression: [R, J row by row]
                J = ufl.diff(R, u)
                return {"RJ": ufl.as_vector(rows + [J[i, j] for i in range(self.n) for j in range(self.n)])}
            c, _, cT = elongation_tensor(M1)
            return {
                "sigma": sigma,
                "Dr": fl.Dr,
                "entropy_production": tissue.entropy_production(L, M_e),
                "c": c,
                "elongation": cT,
            }

        self.exprs = [PointwiseExpression(partial(build, part=part), inputs) for part in ("newton", "diag")]
        self.active = info["active"]

    @staticmethod
    def structure(scene: Scene) -> tuple:
        """What the compiled expressions depend on (not the coefficient values, which are inputs):
        two scenes with the same structure share one compiled problem."""
        m = scene.model
        values, _ = scene_numbers(m, scene.signal)
        active = tuple(sorted(k for k, v in values.items() if is_active(k, v)))
        return (scene.loading.type, m.energy, m.hexagon_factor, m.incompressible, active)


def scene_numbers(model: ModelConfig, signal: SignalConfig) -> tuple[dict[str, float], float]:
    """The [model] coefficients and signal.phi as numbers (a uniform run has no fields)."""
    values = model.coefficient_values()
    numbers = {k: float(v) for k, v in values.items() if isinstance(v, (int, float))}
    bad = [k for k in values if k not in numbers]
    if bad:
        raise UniformStepError(
            f"solver.kind = 'uniform' needs numbers for the model coefficients; model.{bad[0]} is {values[bad[0]]!r}"
        )
    if not isinstance(signal.phi, (int, float)):
        raise UniformStepError("solver.kind = 'uniform' needs a number for signal.phi")
    return numbers, float(signal.phi)


def to_tensor(m: np.ndarray) -> np.ndarray:
    """The 2x2 tensor of M's components (xx, xy, yy)."""
    return np.array([[m[0], m[1]], [m[1], m[2]]])


def spd_failures(m: np.ndarray) -> dict[int, str]:
    """Why uniform M rows (xx, xy, yy; shape (N, 3)) are inadmissible as a step's end state (not
    finite, or not positive-definite by Sylvester's criterion M_xx > 0, det M > 0): row -> reason,
    for the failing rows only: the uniform end-of-step check."""
    m = np.asarray(m, dtype=float).reshape(-1, 3)
    ok = positive_definite_rows(m)
    if ok.all() and np.isfinite(m).all():
        return {}
    bad = np.flatnonzero(~(np.isfinite(m).all(axis=1) & ok))
    return {int(i): f"M lost positive-definiteness (smallest eigenvalue {_min_eigenvalue(m[i]):.3e})" for i in bad}


def _min_eigenvalue(m: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(to_tensor(m)).min()) if np.all(np.isfinite(m)) else -np.inf
