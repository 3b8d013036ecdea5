"""The elastic stress, pressure, c and theta of measured cell shapes, by the simulation's own UFL code.

For each shape tensor M the scene's :class:`~epimech.physics.model.TissueModel` (energy, ``[model]``
coefficients, incompressibility: the same constructor the finite-element forms and the uniform path
use) gives sigma_e(M) = F I + 2 (dF/dM) M (Eq. A3); c and theta come from
:func:`~epimech.physics.tensors.shape_anisotropy` (M = sqrt(det M) exp(c Theta), Eq. 9). The
expression is compiled once by :class:`~epimech.discretisation.pointwise.PointwiseExpression` and evaluated
per cell; no formula is retyped in numpy.

The pressure of a cell is the isotropic part of its elastic stress, P = -tr(sigma_e) / 2 (> 0 in
compression). In the incompressible model sigma_e has no area term (K is inert there: the tissue
pressure p is a Lagrange multiplier that a shape alone does not determine), so P is the
perimeter (junction tension) part only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from epimech.discretisation.pointwise import PointwiseExpression
from epimech.errors import EpimechError
from epimech.physics.model import TissueModel
from epimech.physics.parameters import PARAMETER_NAMES
from epimech.physics.tensors import shape_anisotropy
from epimech.scene import ModelConfig

import ufl


class ModelNumbersError(EpimechError, ValueError):
    """A ``[model]`` coefficient that is a field (expression, region table) where a number is needed."""


def model_numbers(model: ModelConfig) -> dict[str, float]:
    """The ``[model]`` coefficients as numbers; a field value is a :class:`ModelNumbersError`."""
    values = model.coefficient_values()
    bad = [k for k, v in values.items() if isinstance(v, bool) or not isinstance(v, (int, float))]
    if bad:
        raise ModelNumbersError(
            f"model.{bad[0]} = {values[bad[0]]!r}: the stress of measured cells needs a number for every "
            "[model] coefficient (an expression or region table has no value without a mesh)"
        )
    return {k: float(v) for k, v in values.items()}  # type: ignore[arg-type]


class ShapeStress:
    """sigma_e (2, 2), pressure, c and theta of shape tensors M under a scene's ``[model]``."""

    def __init__(self, model: ModelConfig) -> None:
        self.values = model_numbers(model)
        inputs: dict[str, tuple[int, ...]] = {"M": (2, 2), **{f"model_{k}": () for k in PARAMETER_NAMES}}

        def build(C: Mapping[str, Any]) -> dict[str, Any]:
            tissue = TissueModel.from_values(
                self.values,
                lambda name, v: C[f"model_{name}"],
                energy=model.energy,
                hexagon_factor=model.hexagon_factor,
                incompressible=bool(model.incompressible),
            )
            M = C["M"]
            sigma = tissue.elastic_stress(M)
            _, c, theta = shape_anisotropy(M)
            return {"sigma": sigma, "pressure": -0.5 * ufl.tr(sigma), "c": c, "theta": theta}

        self._expr = PointwiseExpression(build, inputs)
        self._expr.set(**{f"model_{k}": (v if np.isfinite(v) else 0.0) for k, v in self.values.items()})

    def __call__(self, M: np.ndarray) -> dict[str, np.ndarray]:
        """For M of shape (n, 2, 2): ``sigma`` (n, 2, 2), ``pressure``, ``c``, ``theta`` (n,)."""
        M = np.asarray(M, dtype=float).reshape(-1, 2, 2)
        if len(M) == 0:
            return {"sigma": np.zeros((0, 2, 2)), "pressure": np.zeros(0), "c": np.zeros(0), "theta": np.zeros(0)}
        out = self._expr.map(M=M)
        assert isinstance(out, dict)  # build returns a mapping of named expressions
        return {
            k: np.asarray(v, dtype=float).reshape((len(M), 2, 2) if k == "sigma" else (len(M),)) for k, v in out.items()
        }
