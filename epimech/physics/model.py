"""The constitutive model assembled from the physics layer: one object the solvers consume.

``TissueModel`` holds an energy density F(M), the active coefficients as UFL scalars and the
incompressibility flag, and turns a velocity gradient L and a shape tensor M into the fluxes
(sigma_e, sigma_p, D_r), the total stress and the rate dM/dt. The finite-element forms, the
uniform path and the analysis tools all call these same methods.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from epimech.physics import couplings, kinematics
from epimech.physics.energy import EnergyDensity, resolve_energy
from epimech.physics.parameters import ACTIVE_COEFFICIENTS, PARAMETER_NAMES, Coefficients, is_active
from epimech.physics.stress import elastic_stress
from epimech.physics.tensors import I2, Expr, dev, sym

#: Coefficients with no effect in the incompressible model: pure pressures (absorbed into p) or
#: multiples of tr D = 0 (SI Sec. B, "Incompressible case", Eqs. B15-B18).
INCOMPRESSIBLE_INERT = ("K", "eta_bulk", "mu1", "mu2", "nu3", "zeta1")


def _kept(name: str, v: Any, incompressible: bool) -> bool:
    """Whether the value ``v`` of parameter ``name`` gives a term: a float that makes its term vanish
    (0, or inf for eta1/eta2) does not, nor does an inert coefficient of the incompressible model."""
    if name == "M0" or (incompressible and name in INCOMPRESSIBLE_INERT):
        return False
    return not isinstance(v, (int, float)) or is_active(name, float(v))


def model_coefficients(
    values: Mapping[str, Any], constant: Callable[[str, float], Expr], incompressible: bool, Q: Expr | None = None
) -> Coefficients:
    """The model's coefficients (one place that decides which terms are assembled).

    ``values`` maps parameter names to floats or to UFL expressions (spatially varying fields).
    A float that makes its term vanish is left out, so the term is not assembled; a UFL value is
    always kept. ``constant(name, value)`` makes the UFL object for a float (a
    ``dolfinx.fem.Constant`` in the FE forms, so changing it never recompiles). A partner without
    its term is dropped too (A0 without K, dmu without an active coefficient, active coefficients
    with dmu = 0); zetaQ/betaQ active without a signal Q is an error.
    """
    unknown = set(values) - set(PARAMETER_NAMES)
    if unknown:
        raise KeyError(f"unknown model parameter(s): {sorted(unknown)}")
    kept = {n: v for n, v in values.items() if _kept(n, v, incompressible)}
    if "K" not in kept:
        kept.pop("A0", None)
    if "dmu" not in kept or not any(a in kept for a in ACTIVE_COEFFICIENTS):
        for name in (*ACTIVE_COEFFICIENTS, "dmu"):
            kept.pop(name, None)
    out = {n: constant(n, float(v)) if isinstance(v, (int, float)) else v for n, v in kept.items()}
    if "zetaQ" in out or "betaQ" in out:
        if Q is None:
            raise ValueError("zetaQ/betaQ are active but no signal direction (signal.phi or a field n) is given")
        out["Q"] = Q
    return Coefficients(**out)


@dataclass
class Fluxes:
    """Everything the constitutive law gives at one (L, M)."""

    D: Expr
    sigma_e: Expr
    sigma_p: Expr
    Dr: Expr

    def stress(self, p: Expr | None = None) -> Expr:
        """Total stress sigma = sigma_e + sigma_p (Eq. 10), minus p I where a pressure exists (Eq. B15)."""
        s = self.sigma_e + self.sigma_p
        return s if p is None else s - p * I2


@dataclass
class TissueModel:
    """Energy + Onsager couplings + kinematics (paper Eqs. 2, 5-8, 10, 15-16, 22-23)."""

    energy: EnergyDensity
    coefficients: Coefficients
    incompressible: bool = True
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_values(
        cls,
        values: Mapping[str, Any],
        constant: Callable[[str, float], Expr],
        *,
        energy: str | EnergyDensity = "isotropic",
        hexagon_factor: bool = False,
        incompressible: bool = True,
        Q: Expr | None = None,
    ) -> TissueModel:
        c = model_coefficients(values, constant, incompressible, Q)
        return cls(resolve_energy(energy, hexagon_factor), c, incompressible, {"active": sorted(c.names())})

    def strain_rate(self, L: Expr) -> Expr:
        """D = sym L; in the incompressible model its deviator (tr D = div v = 0, Eq. B15)."""
        D = sym(L)
        return dev(D) if self.incompressible else D

    def elastic_stress(self, M: Expr) -> Expr:
        """sigma_e = F I + 2 (dF/dM) M (Eq. A3)."""
        return elastic_stress(self.energy, M, self.coefficients)

    def fluxes(self, L: Expr, M: Expr) -> Fluxes:
        """D, sigma_e (Eq. A3), sigma_p (Eqs. 15, 22) and D_r (Eqs. 16, 23) at one (L, M)."""
        D = self.strain_rate(L)
        se = self.elastic_stress(M)
        c = self.coefficients
        return Fluxes(D, se, couplings.dissipative_stress(D, M, se, c), couplings.rearrangement_rate(D, M, se, c))

    def stress(self, L: Expr, M: Expr, p: Expr | None = None) -> Expr:
        """Total stress sigma = sigma_e + sigma_p (Eq. 10), minus p I in the incompressible model (Eq. B15)."""
        return self.fluxes(L, M).stress(p if self.incompressible else None)

    def shape_rate(self, L: Expr, M: Expr) -> Expr:
        """dM/dt = (L - D_r) M + M (L - D_r)^T (Eq. 2), D_r from Eq. 16."""
        return kinematics.shape_rate(M, L, self.fluxes(L, M).Dr)

    def external_force(self, v: Expr) -> Expr | None:
        """f_ex = -xi v, substrate friction in the force balance div sigma = -f_ex (Eq. 17); None if xi = 0."""
        xi = self.coefficients.xi
        return None if xi is None else -xi * v

    def entropy_production(self, L: Expr, M: Expr) -> Expr:
        """T s_dot = sigma_p : D + sigma_e' : D_r (Eq. 11)."""
        f = self.fluxes(L, M)
        return couplings.entropy_production(f.D, f.sigma_p, f.sigma_e, f.Dr)
