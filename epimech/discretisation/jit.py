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
import dolfinx
import ufl
from ufl.classes import Label
from ufl.corealg.map_dag import map_expr_dag
from ufl.corealg.multifunction import MultiFunction

from epimech.physics.tensors import Expr


class _RenumberLabels(MultiFunction):
    """Give the k-th distinct ``Label`` met (one pass over the DAG) the count k."""

    expr = MultiFunction.reuse_if_untouched

    def __init__(self) -> None:
        super().__init__()
        self.labels: dict[Label, Label] = {}

    def label(self, o: Label) -> Label:
        return self.labels.setdefault(o, Label(len(self.labels)))


def canonical(e: Expr) -> ufl.core.expr.Expr:
    """``e`` with its variable labels renumbered from 0 (the same expression, a stable signature)."""
    return map_expr_dag(_RenumberLabels(), ufl.as_ufl(e))


def expression(e: Expr, points: np.ndarray, **kwargs: Any) -> dolfinx.fem.Expression:
    """``dolfinx.fem.Expression`` of :func:`canonical` ``(e)`` at the reference ``points``."""
    return dolfinx.fem.Expression(canonical(e), points, **kwargs)
