"""The constitutive model assembled from the physics layer: one object the solvers consume.

``TissueModel`` holds an energy density F(M), the active coefficients as UFL scalars and the
incompressibility flag, and turns a velocity gradient L and a shape tensor M into the fluxes
(sigma_e, sigma_p, D_r), the total stress and the rate dM/dt. The finite-element forms, the
homogeneous path and the analysis tools all call these same methods.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import ufl

from epimech.physics import couplings
from epimech.physics import kinematics
from epimech.physics.energy import EnergyDensity, resolve_energy
from epimech.physics.parameters import ACTIVE_COEFFICIENTS, PARAMETER_NAMES, is_active
from epimech.physics.stress import elastic_stress
from epimech.physics.tensors import I2, Expr, dev, sym

#: Coefficients with no effect in the incompressible model: pure pressures (absorbed into p) or
#: multiples of tr D = 0 (SI, "Incompressible case").
INCOMPRESSIBLE_INERT = ("K", "eta_bulk", "mu1", "mu2", "nu3", "zeta1")



def coefficient_map(values: Mapping[str, Any], constant: Callable[[str, float], Expr],
                    incompressible: bool, Q: Expr | None = None) -> dict[str, Expr]:
    """UFL coefficients of the active terms.

    ``values`` maps parameter names to floats or to UFL expressions (spatially varying fields).
    A float that makes its term vanish (0, or inf for eta1/eta2) is left out, so the term is not
    assembled; a UFL value is always kept. ``constant(name, value)`` makes the UFL object for a
    float (a ``dolfinx.fem.Constant`` in the FE forms, so changing it never recompiles).
    """
    unknown = set(values) - set(PARAMETER_NAMES)
    if unknown:
        raise KeyError(f"unknown model parameter(s): {sorted(unknown)}")
    out: dict[str, Expr] = {}
    for name, v in values.items():
        if incompressible and name in INCOMPRESSIBLE_INERT:
            continue
        if name == "M0":
            continue  # an initial condition, not a coefficient
        if isinstance(v, (int, float)):
            if not is_active(name, float(v)):
                continue
            out[name] = constant(name, float(v))
        else:
            out[name] = v
    if "K" not in out:
        out.pop("A0", None)
    if "dmu" in out and not any(a in out for a in ACTIVE_COEFFICIENTS):
        out.pop("dmu")
    if "dmu" not in out:
        for a in ACTIVE_COEFFICIENTS:
            out.pop(a, None)
    needs_Q = "dmu" in out and ("zetaQ" in out or "betaQ" in out)
    if needs_Q:
        if Q is None:
            raise ValueError("zetaQ/betaQ are active but no signal direction (signal.phi or a field n) is given")
        out["Q"] = Q
    else:
        out.pop("zetaQ", None)
        out.pop("betaQ", None)
    return out


@dataclass
class Fluxes:
    """Everything the constitutive law gives at one (L, M)."""

    D: Expr
    sigma_e: Expr
    sigma_p: Expr
    Dr: Expr

    def stress(self, p: Expr | None = None) -> Expr:
        """Total stress sigma = sigma_e + sigma_p (Eq. 11), minus p I where a pressure is given."""
        s = self.sigma_e + self.sigma_p
        return s - p * I2 if p is not None else s

    @property
    def Ds(self) -> Expr:
        """D_s = D - D_r (Eq. 1)."""
        return self.D - self.Dr

    def stress(self, p: Expr | None = None) -> Expr:
        """Total stress sigma = sigma_e + sigma_p (Eq. 11), minus p I where a pressure exists."""
        s = self.sigma_e + self.sigma_p
        return s if p is None else s - p * I2


@dataclass
class TissueModel:
    """Energy + Onsager couplings + kinematics (paper Eqs. 2, 5-8, 11, 15-16, 24-25)."""

    energy: EnergyDensity
    coefficients: Mapping[str, Expr]
    incompressible: bool = True
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_values(cls, values: Mapping[str, Any], constant: Callable[[str, float], Expr], *,
                    energy: str | EnergyDensity = "isotropic", hexagon_factor: bool = False,
                    incompressible: bool = True, Q: Expr | None = None) -> "TissueModel":
        c = coefficient_map(values, constant, incompressible, Q)
        return cls(resolve_energy(energy, hexagon_factor), c, incompressible,
                   {"active": sorted(k for k in c if k != "Q")})

    def strain_rate(self, L: Expr) -> Expr:
        """D = sym L; in the incompressible model its deviator (tr D = div v = 0, SI)."""
        D = sym(L)
        return dev(D) if self.incompressible else D

    def elastic_stress(self, M: Expr) -> Expr:
        return elastic_stress(self.energy, M, self.coefficients)

    def fluxes(self, L: Expr, M: Expr) -> Fluxes:
        D = self.strain_rate(L)
        se = self.elastic_stress(M)
        c = self.coefficients
        return Fluxes(D, se, couplings.dissipative_stress(D, M, se, c), couplings.rearrangement_rate(D, M, se, c))

    def stress(self, L: Expr, M: Expr, p: Expr | None = None) -> Expr:
        """Total stress sigma = sigma_e + sigma_p (Eq. 11), minus p I in the incompressible model."""
        return self.fluxes(L, M).stress(p if self.incompressible else None)

    def shape_rate(self, L: Expr, M: Expr) -> Expr:
        """dM/dt = (L - D_r) M + M (L - D_r)^T (Eq. 2), D_r from Eq. 16."""
        return kinematics.shape_rate(M, L, self.fluxes(L, M).Dr)

    def external_force(self, v: Expr) -> Expr | None:
        """f_ex = -xi v, substrate friction in the force balance div sigma = -f_ex (Eq. 17); None if xi = 0."""
        xi = self.coefficients.get("xi")
        return None if xi is None else -xi * v

    def entropy_production(self, L: Expr, M: Expr) -> Expr:
        f = self.fluxes(L, M)
        return couplings.entropy_production(f.D, f.sigma_p, f.sigma_e, f.Dr)
