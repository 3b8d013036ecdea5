"""Scene values of the model coefficients and of the signal, as UFL objects on a mesh.

A number becomes a ``dolfinx.fem.Constant`` (so that changing it never recompiles a form).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from . import _dolfinx  # noqa: F401
import dolfinx
import ufl

from .model import TissueModel
from .parameters import PARAMETER_NAMES
from .tensors import Expr, direction, signal_tensor


class CoefficientFactory:
    """Turns scene values into UFL coefficients on ``mesh`` and remembers the Constants it made."""

    def __init__(self, mesh: dolfinx.mesh.Mesh | None, namespace: Mapping[str, Any] | None = None) -> None:
        self.mesh = mesh
        self.namespace = dict(namespace or {})
        self.constants: dict[str, dolfinx.fem.Constant] = {}

    def constant(self, name: str, value: float) -> Expr:
        if self.mesh is None:  # no mesh (pointwise evaluation): a UFL literal
            return ufl.as_ufl(float(value))
        c = dolfinx.fem.Constant(self.mesh, float(value))
        self.constants[name] = c
        return c

    def model_values(self, model: Mapping[str, Any]) -> dict[str, Any]:
        """The [model] coefficients by name (numbers stay numbers: zero terms are then left out)."""
        return {k: model[k] for k in PARAMETER_NAMES}

    def signal(self, signal: Mapping[str, Any]) -> Expr:
        """Q = n (x) n - I/2 with n = (cos phi, sin phi) (Eq. 24)."""
        return signal_tensor(direction(ufl.as_ufl(float(signal["phi"]))))

    def tissue_model(self, scene: Mapping[str, Any]) -> TissueModel:
        """The model of a scene's [model] and [signal] tables, its numbers as Constants of this factory."""
        m = scene["model"]
        return TissueModel.from_values(self.model_values(m), self.constant, energy=m["energy"],
                                       hexagon_factor=m["hexagon_factor"], incompressible=bool(m["incompressible"]),
                                       Q=self.signal(scene["signal"]))
