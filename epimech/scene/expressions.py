"""Scene expressions: strings such as ``"rate * x * (1 - y)"`` turned into UFL expressions.

An expression may use the coordinates ``x``, ``y`` (of the configuration where it is evaluated),
the time ``t``, the names a scene provides (e.g. ``rate``), and the functions below. It is
compiled into the forms (or into a DOLFINx ``Expression``), so a time-dependent value never
needs a recompilation: only the ``Constant`` holding t changes.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Mapping
from typing import Any

from epimech.errors import EpimechError
from epimech.physics.tensors import Expr

import ufl

FUNCTIONS: dict[str, Any] = {
    "sin": ufl.sin,
    "cos": ufl.cos,
    "tan": ufl.tan,
    "exp": ufl.exp,
    "ln": ufl.ln,
    "log": ufl.ln,
    "sqrt": ufl.sqrt,
    "abs": abs,
    "tanh": ufl.tanh,
    "sinh": ufl.sinh,
    "cosh": ufl.cosh,
    "atan": ufl.atan,
    "atan2": ufl.atan2,
    "min": ufl.min_value,
    "max": ufl.max_value,
    "conditional": ufl.conditional,
    "lt": ufl.lt,
    "le": ufl.le,
    "gt": ufl.gt,
    "ge": ufl.ge,
    "pi": math.pi,
    "e": math.e,
}

#: Names a scene value (a model coefficient, the signal angle) may use to vary in space and time:
#: the evaluation position x, y, the initial (material) position X, Y and the time t.
FIELD_NAMES = ("x", "y", "X", "Y", "t")

_ALLOWED_NODES = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    ast.Add,
    ast.Sub,
    ast.Mult,
    ast.Div,
    ast.Pow,
    ast.USub,
    ast.UAdd,
)


class ExpressionError(EpimechError, ValueError):
    """An expression that cannot be parsed or uses an unknown name."""


def names_in(text: str) -> set[str]:
    """The free names an expression uses."""
    return {n.id for n in ast.walk(ast.parse(text, mode="eval")) if isinstance(n, ast.Name)}


def check_expression(text: str, names: set[str] | frozenset[str], where: str) -> None:
    """Syntax and free names of an expression (before any mesh exists); errors name ``where``."""
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as e:
        raise ExpressionError(f"'{where}' = {text!r} is not a valid expression ({e.msg})") from None
    bad = [type(n).__name__ for n in ast.walk(tree) if not isinstance(n, _ALLOWED_NODES)]
    if bad:
        raise ExpressionError(f"'{where}' = {text!r}: '{bad[0]}' is not allowed in expressions")
    unknown = sorted(names_in(text) - set(names) - set(FUNCTIONS))
    if unknown:
        raise ExpressionError(
            f"'{where}' = {text!r}: unknown name(s) {unknown}; an expression may use "
            f"{sorted(names)} and the functions {sorted(FUNCTIONS)}"
        )


def to_ufl(value: float | int | str, namespace: Mapping[str, Any], where: str = "expression") -> Expr:
    """A number or an expression string as a UFL expression; errors name ``where``."""
    if isinstance(value, bool):
        raise ExpressionError(f"'{where}': expected a number or an expression, got {value!r}")
    if isinstance(value, (int, float)):
        return ufl.as_ufl(float(value))
    if not isinstance(value, str):
        raise ExpressionError(f"'{where}': expected a number or an expression, got {value!r}")
    try:
        tree = ast.parse(value, mode="eval")
    except SyntaxError as e:
        raise ExpressionError(f"'{where}' = {value!r} is not a valid expression ({e.msg})") from None
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ExpressionError(f"'{where}' = {value!r}: '{type(node).__name__}' is not allowed in expressions")
    scope = {**FUNCTIONS, **namespace}
    unknown = sorted(names_in(value) - set(scope))
    if unknown:
        raise ExpressionError(f"'{where}' = {value!r}: unknown name(s) {unknown}; available: {sorted(scope)}")
    try:
        out = eval(compile(tree, where, "eval"), {"__builtins__": {}}, scope)  # noqa: S307 (AST-checked)
    except Exception as e:  # noqa: BLE001 - report any evaluation problem with its location
        raise ExpressionError(f"'{where}' = {value!r} cannot be evaluated: {e}") from None
    return ufl.as_ufl(out)
