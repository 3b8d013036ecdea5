"""Compiled UFL expressions whose JIT signature is stable within a process.

The elastic stress is ``ufl.diff`` of F with respect to ``ufl.variable(M)`` (Eq. A3), and a
``Variable`` carries a ``Label`` with a process-wide counter. FFCx hashes a form with its labels
renumbered but hashes an expression with their raw counts, so every new model in the same process
(a sweep, a figure script running several scenes, the test suite) produced a new signature and
recompiled its expressions. :func:`expression` first renumbers the labels in the order they occur:
the same scene then always gives the same signature and hits the FFCx cache.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.physics.labels import canonical
from epimech.physics.tensors import Expr

import dolfinx


def expression(e: Expr, points: np.ndarray, **kwargs: Any) -> dolfinx.fem.Expression:
    """``dolfinx.fem.Expression`` of :func:`canonical` ``(e)`` at the reference ``points``."""
    return dolfinx.fem.Expression(canonical(e), points, **kwargs)
