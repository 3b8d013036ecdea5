"""Scene values of the model coefficients and of the signal, as UFL objects on a domain.

A scene value is one of (docs/geometry.md):

- a number: a ``dolfinx.fem.Constant`` (changing it never recompiles a form); a number that makes
  its term vanish stays a number, so :func:`epimech.physics.model.model_coefficients` leaves the term out;
- a table ``{region = number}``: a DG0 field built from the cell tags (cells of unlisted regions
  take the parameter's default); a table whose values are all equal is that number;
- an expression string of ``x, y`` (the configuration where the physics is evaluated), ``X, Y``
  (the initial position of the material point), ``t`` (the scheme's evaluation time, a Constant)
  and the scene constants: compiled into the forms. An expression without any of these names is
  evaluated once and treated as the number it is.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.physics.parameters import DEFAULTS, PARAMETER_NAMES
from epimech.physics.tensors import Expr, direction, signal_tensor
from epimech.scene.expressions import FIELD_NAMES, ExpressionError, names_in, to_ufl
from epimech.scene.schema import ModelConfig, SignalConfig
from geometry import Domain, GeometryError

import dolfinx
import ufl


class CoefficientFactory:
    """Turns scene values into UFL coefficients on ``domain`` and remembers the objects it made.

    ``x`` is the position where the physics is evaluated (the Lagrangian frame's x_e), ``X`` the
    initial position of each material point and ``t`` the evaluation time (UFL scalars).
    """

    def __init__(
        self,
        domain: Domain | dolfinx.mesh.Mesh,
        namespace: Mapping[str, Any] | None = None,
        *,
        x: Expr | None = None,
        X: Expr | None = None,
        t: Expr | None = None,
    ) -> None:
        self.domain = domain if isinstance(domain, Domain) else Domain(domain)
        self.mesh = self.domain.mesh
        self.namespace = dict(namespace or {})
        self.x = x if x is not None else ufl.SpatialCoordinate(self.mesh)
        self.X = X if X is not None else self.x
        self.t = t if t is not None else ufl.as_ufl(0.0)
        self.constants: dict[str, dolfinx.fem.Constant] = {}
        self.fields: dict[str, dolfinx.fem.Function] = {}

    def with_configuration(self, x: Expr, t: Expr) -> CoefficientFactory:
        """The same values (same Constants and region fields) evaluated at another (x, t)."""
        other = CoefficientFactory(self.domain, self.namespace, x=x, X=self.X, t=t)
        other.constants, other.fields = self.constants, self.fields
        return other

    # ------------------------------------------------------------------------------------
    def constant(self, name: str, value: float) -> Expr:
        if name not in self.constants:
            self.constants[name] = dolfinx.fem.Constant(self.mesh, float(value))
        return self.constants[name]

    def expression_namespace(self) -> dict[str, Any]:
        return {**self.namespace, "x": self.x[0], "y": self.x[1], "X": self.X[0], "Y": self.X[1], "t": self.t}

    def value(self, name: str, v: Any, default: float | None = None) -> float | Expr:
        """A scene value as a float (uniform) or a UFL expression (a field); ``name`` is its scene key.

        The values were validated when the scene was loaded (epimech.scene.schema); they are not
        checked again here.
        """
        if isinstance(v, Mapping):
            return self.region_field(name, v, default)
        if isinstance(v, str):
            if not set(names_in(v)) & (set(FIELD_NAMES) | set(self.namespace)):
                try:
                    return float(to_ufl(v, {}, name))
                except (TypeError, ValueError):
                    raise ExpressionError(f"'{name}' = {v!r} does not evaluate to a number") from None
            return to_ufl(v, self.expression_namespace(), name)
        return float(v)

    def region_field(self, name: str, table: Mapping[str, Any], default: float | None) -> float | Expr:
        """A DG0 field with one value per region (cell tags); unlisted regions take ``default``.

        A field is made once per scene key and shared by every factory made by :meth:`with_configuration`.
        """
        if name in self.fields:
            return self.fields[name]
        d = self.domain
        ids = {r: d.region_id(r) for r in table}  # GeometryError names an unknown region
        values = {r: float(x) for r, x in table.items()}
        unlisted = sorted(set(d.regions) - set(table))
        used = set(values.values())
        if unlisted:
            if default is None:
                raise GeometryError(f"'{name}': no value for region(s) {unlisted} and no default")
            used.add(float(default))
        if len(used) == 1:
            return used.pop()
        V = dolfinx.fem.functionspace(self.mesh, ("DG", 0))
        f = dolfinx.fem.Function(V, name=name)
        f.x.array[:] = float(default) if default is not None else np.nan
        for r in ids:
            f.x.array[d.region_cells(r)] = values[r]
        f.x.scatter_forward()
        self.fields[name] = f
        return f

    # ------------------------------------------------------------------------------------
    def model_values(self, model: ModelConfig | Mapping[str, Any]) -> dict[str, float | Expr]:
        """The [model] coefficients by name: floats stay floats (zero terms are then left out),
        region tables and expressions become UFL fields."""
        values = model.coefficient_values() if isinstance(model, ModelConfig) else model
        return {k: self.value(f"model.{k}", values[k], DEFAULTS[k]) for k in PARAMETER_NAMES}

    def signal(self, signal: SignalConfig | Mapping[str, Any]) -> Expr:
        """Q = n (x) n - I/2 with n = (cos phi, sin phi) (Eqs. 22-23, C11); phi a number or a field."""
        phi = signal.phi if isinstance(signal, SignalConfig) else signal["phi"]
        return signal_tensor(direction(ufl.as_ufl(self.value("signal.phi", phi, np.pi / 2))))
