"""Loadings: named experiments that set boundary conditions and time-dependent scene constants."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from . import _dolfinx  # noqa: F401
import dolfinx

from .scene import SceneError


@dataclass
class Loading:
    """Boundary entries (as in [[boundary]]), named constants for expressions, and breakpoints."""

    boundaries: list[dict[str, Any]] = field(default_factory=list)
    constants: dict[str, dolfinx.fem.Constant] = field(default_factory=dict)
    breakpoints: list[float] = field(default_factory=list)
    update: Callable[[float], None] = lambda t: None  # called with t_n + theta dt before each step
    info: dict[str, Any] = field(default_factory=dict)


def stretch(mesh: dolfinx.mesh.Mesh, rate: float, ratio: float) -> Loading:
    """Uniaxial stretch at constant area (paper Fig. 3a): d_x v_x = rate until L_x = ratio L0, then held.

    The rectangle [0, L0]^2 keeps x = 0 (left) and y = 0 (bottom) fixed in the normal direction and
    slides along them; the right side moves with v_x = lam(t) x, the top is traction-free. The
    uniform flow v = lam(t) (x, -y) satisfies these conditions exactly.
    """
    lam = dolfinx.fem.Constant(mesh, 0.0)
    t_stop = math.log(ratio) / rate

    def update(t: float) -> None:
        # t is the step's evaluation time; a step ending at t_stop (backward Euler, BDF2: t = t_n+1)
        # still stretches: steps never straddle the breakpoint, so only t > t_stop is the hold
        lam.value = rate if t <= t_stop * (1.0 + 1e-12) else 0.0

    b = [
        {"name": "left", "type": "velocity", "value": [0.0, "free"]},
        {"name": "right", "type": "velocity", "value": ["lam * x", "free"]},
        {"name": "bottom", "type": "velocity", "value": ["free", 0.0]},
        {"name": "top", "type": "free", "value": None},
    ]
    return Loading(b, {"lam": lam}, [t_stop], update, {"t_stop": t_stop, "rate": rate, "ratio": ratio})


def build_loading(loading: dict[str, Any], mesh: dolfinx.mesh.Mesh) -> Loading:
    kind = loading["type"]
    if kind == "none":
        return Loading()
    if kind == "stretch":
        return stretch(mesh, loading["rate"], loading["ratio"])
    raise SceneError(f"loading.type = {kind!r} is not known")


def merged_boundaries(loading: Loading, user: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    """The loading's boundary entries plus the scene's [[boundary]] list; a boundary set twice is an error."""
    seen = {b["name"] for b in loading.boundaries}
    for b in user:
        if b["name"] in seen:
            raise SceneError(f"boundary '{b['name']}' is set by loading.type = '{kind}' and again in [[boundary]]")
        seen.add(b["name"])
    return loading.boundaries + list(user)
