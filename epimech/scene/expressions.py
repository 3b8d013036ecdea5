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

import basix.ufl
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

#: Limits of an expression: its length, and the depth of its syntax tree (deeper trees overflow the
#: parser's and the form compiler's recursion).
MAX_LENGTH = 4000
MAX_DEPTH = 64

#: Float versions of the functions, used when every argument is a number: constant arithmetic is
#: done in floats (an integer power such as 9**9**9 is never computed exactly) and must stay finite.
_FLOAT_FUNCTIONS: dict[str, Any] = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "exp": math.exp,
    "ln": math.log,
    "log": math.log,
    "sqrt": math.sqrt,
    "abs": abs,
    "tanh": math.tanh,
    "sinh": math.sinh,
    "cosh": math.cosh,
    "atan": math.atan,
    "atan2": math.atan2,
    "min": min,
    "max": max,
}

_BINARY: dict[type, Any] = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
    ast.Pow: lambda a, b: a**b,
}
_UNARY: dict[type, Any] = {ast.USub: lambda a: -a, ast.UAdd: lambda a: +a}

_ALLOWED_NODES = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    *_BINARY,
    *_UNARY,
)


class ExpressionError(EpimechError, ValueError):
    """An expression that cannot be parsed, uses an unknown name, or whose constant arithmetic fails."""


def _shown(text: str) -> str:
    """``text`` quoted for a message, shortened if long."""
    return repr(text if len(text) <= 80 else text[:60] + f"... ({len(text)} characters)")


def _depth(tree: ast.AST) -> int:
    """Depth of a syntax tree (iteratively: a deep tree must not overflow the stack here)."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        stack.extend((child, d + 1) for child in ast.iter_child_nodes(node))
    return deepest


def parse(text: str, where: str) -> ast.Expression:
    """The checked syntax tree of an expression: its length, syntax, nodes, depth and constants."""
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"'{where}' = {_shown(text)}: longer than {MAX_LENGTH} characters")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as e:
        raise ExpressionError(f"'{where}' = {_shown(text)} is not a valid expression ({e.msg})") from None
    except (RecursionError, MemoryError, ValueError) as e:
        raise ExpressionError(f"'{where}' = {_shown(text)} cannot be parsed ({type(e).__name__}: {e})") from None
    if _depth(tree) > MAX_DEPTH:
        raise ExpressionError(f"'{where}' = {_shown(text)}: nested deeper than {MAX_DEPTH} levels")
    for node in ast.walk(tree):
        if not isinstance(node, _ALLOWED_NODES):
            raise ExpressionError(f"'{where}' = {_shown(text)}: '{type(node).__name__}' is not allowed in expressions")
        if isinstance(node, ast.Constant):
            v = node.value
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ExpressionError(f"'{where}' = {_shown(text)}: {v!r} is not a number")
            if not math.isfinite(float(v)):
                raise ExpressionError(f"'{where}' = {_shown(text)}: the constant {v!r} is not finite")
        if isinstance(node, ast.Call) and not (
            isinstance(node.func, ast.Name) and callable(FUNCTIONS.get(node.func.id))
        ):
            raise ExpressionError(
                f"'{where}' = {_shown(text)}: only the functions {sorted(_FLOAT_FUNCTIONS)} and "
                "conditional, lt, le, gt, ge can be called"
            )
    return tree


def names_in(text: str) -> set[str]:
    """The free names an expression uses (an expression that does not parse has none)."""
    try:
        tree = parse(text, "expression")
    except ExpressionError:
        return set()
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}


class _Evaluator:
    """Evaluates a checked tree: numbers in floats (finite, or an error), anything else in UFL."""

    def __init__(self, scope: Mapping[str, Any], text: str, where: str) -> None:
        self.scope, self.text, self.where = scope, text, where

    def fail(self, why: str) -> ExpressionError:
        return ExpressionError(f"'{self.where}' = {_shown(self.text)}: {why}")

    def number(self, value: Any, what: str) -> Any:
        if isinstance(value, complex):
            raise self.fail(f"{what} is not a real number")
        if isinstance(value, (int, float)) and not math.isfinite(value):
            raise self.fail(f"{what} overflows (= {value})")
        return float(value) if isinstance(value, int) and not isinstance(value, bool) else value

    def apply(self, f: Any, args: list[Any], what: str) -> Any:
        try:
            return self.number(f(*args), what)
        except ExpressionError:
            raise
        except (ArithmeticError, ValueError, TypeError) as e:
            raise self.fail(f"{what}: {type(e).__name__}: {e}") from None

    def eval(self, node: ast.AST) -> Any:
        if isinstance(node, ast.Expression):
            return self.eval(node.body)
        if isinstance(node, ast.Constant):
            return float(node.value)  # type: ignore[arg-type]  # a number: checked by parse()
        if isinstance(node, ast.Name):
            value = self.scope[node.id]
            if callable(value) and not isinstance(value, ufl.core.expr.Expr):
                raise self.fail(f"the function '{node.id}' is used as a value")
            return value
        if isinstance(node, ast.UnaryOp):
            return self.apply(_UNARY[type(node.op)], [self.eval(node.operand)], ast.unparse(node))
        if isinstance(node, ast.BinOp):
            a, b = self.eval(node.left), self.eval(node.right)
            return self.apply(_BINARY[type(node.op)], [a, b], ast.unparse(node))
        assert isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        args = [self.eval(a) for a in node.args]
        name = node.func.id
        numeric = all(isinstance(a, float) for a in args)
        f = _FLOAT_FUNCTIONS[name] if numeric and name in _FLOAT_FUNCTIONS else FUNCTIONS[name]
        return self.apply(f, args, ast.unparse(node))


def _placeholders(names: set[str] | frozenset[str]) -> dict[str, Any]:
    """A symbolic UFL constant for each free name, to evaluate a field expression before any mesh exists."""
    domain = ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))
    return {n: ufl.Constant(domain) for n in names}


def check_expression(text: str, names: set[str] | frozenset[str], where: str) -> None:
    """Syntax, free names and constant arithmetic of an expression (before any mesh exists, with a
    symbol for each name); errors name ``where``."""
    unknown = sorted(names_in_checked(text, where) - set(names) - set(FUNCTIONS))
    if unknown:
        raise ExpressionError(
            f"'{where}' = {_shown(text)}: unknown name(s) {unknown}; an expression may use "
            f"{sorted(names)} and the functions {sorted(FUNCTIONS)}"
        )
    to_ufl(text, _placeholders(set(names)), where)


def names_in_checked(text: str, where: str) -> set[str]:
    """The free names of an expression, which must parse (:func:`parse`; errors name ``where``)."""
    return {n.id for n in ast.walk(parse(text, where)) if isinstance(n, ast.Name)}


def to_ufl(value: float | int | str, namespace: Mapping[str, Any], where: str = "expression") -> Expr:
    """A number or an expression string as a UFL expression; errors name ``where``."""
    if isinstance(value, bool):
        raise ExpressionError(f"'{where}': expected a number or an expression, got {value!r}")
    if isinstance(value, (int, float)):
        return ufl.as_ufl(float(value))
    if not isinstance(value, str):
        raise ExpressionError(f"'{where}': expected a number or an expression, got {value!r}")
    tree = parse(value, where)
    scope = {**FUNCTIONS, **namespace}
    unknown = sorted(names_in_checked(value, where) - set(scope))
    if unknown:
        raise ExpressionError(f"'{where}' = {_shown(value)}: unknown name(s) {unknown}; available: {sorted(scope)}")
    out = _Evaluator(scope, value, where).eval(tree)
    try:
        result = ufl.as_ufl(out)
    except (TypeError, ValueError) as e:
        raise ExpressionError(f"'{where}' = {_shown(value)} is not a scalar expression ({e})") from None
    if isinstance(result, ufl.classes.Condition) or result.ufl_shape != ():
        raise ExpressionError(f"'{where}' = {_shown(value)} is not a scalar expression")
    return result
