"""Stable variable labels: the same UFL expression gives the same JIT signature within a process.

The elastic stress is ``ufl.diff`` of F with respect to ``ufl.variable(M)`` (Eq. A3), and a
``Variable`` carries a ``Label`` with a process-wide counter. FFCx hashes a form with its labels
renumbered but hashes an expression with their raw counts, so every new model in the same process
(a sweep, a figure script running several scenes, the test suite) gave its expressions a new
signature and recompiled them. :func:`canonical` renumbers the labels in the order they occur: the
same expression then always has the same signature and hits the FFCx cache.
"""

from __future__ import annotations

from epimech.physics.tensors import Expr

import ufl
from ufl.classes import Label
from ufl.corealg.map_dag import map_expr_dag
from ufl.corealg.multifunction import MultiFunction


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
