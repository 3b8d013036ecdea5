"""Numerical evaluation of the physics layer's UFL expressions at given tensor values.

The homogeneous (uniform-field) path, the stability analysis and the vertex-model comparison
evaluate exactly the UFL code the finite-element forms use: inputs become ``Constant`` s on a
one-cell mesh, the expression is compiled once by FFCx (cached on disk) and evaluated for
numbers in ~10 microseconds. No formula is retyped in numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from epimech import _dolfinx  # noqa: F401  (import order: dolfinx_solver first)
from epimech.discretisation import jit
from epimech.physics.tensors import Expr

import dolfinx
import ufl
from mpi4py import MPI

Build = Callable[[Mapping[str, Expr]], "Expr | Mapping[str, Expr]"]


class PointwiseExpression:
    """UFL expression(s) of named constant inputs, compiled once and evaluated for numbers.

    ``build`` receives a mapping name -> UFL ``Constant`` of the shapes in ``inputs`` and returns
    one expression or a mapping of named expressions. Calling the object with numbers for every
    input returns a numpy array (or a dict of arrays) of the expression's shape.
    """

    def __init__(self, build: Build, inputs: Mapping[str, tuple[int, ...]], jit_options: dict | None = None) -> None:
        self.mesh = dolfinx.mesh.create_rectangle(MPI.COMM_SELF, [[0.0, 0.0], [1.0, 1.0]], [1, 1])
        self.constants = {name: dolfinx.fem.Constant(self.mesh, np.zeros(shape)) for name, shape in inputs.items()}
        out = build(self.constants)
        self._single = not isinstance(out, Mapping)
        exprs = {"_": out} if self._single else dict(out)
        X = np.array([[1.0 / 3.0, 1.0 / 3.0]])
        self._compiled = {
            k: jit.expression(e, X, comm=MPI.COMM_SELF, jit_options=jit_options) for k, e in exprs.items()
        }
        self._shapes = {k: ufl.as_ufl(e).ufl_shape for k, e in exprs.items()}
        self._cells = np.array([0], dtype=np.int32)

    def set(self, **values: np.ndarray | float) -> None:
        for name, v in values.items():
            self.constants[name].value[...] = v

    def evaluate(self) -> np.ndarray | dict[str, np.ndarray]:
        res = {k: e.eval(self.mesh, self._cells).reshape(self._shapes[k]) for k, e in self._compiled.items()}
        return res["_"] if self._single else res

    def __call__(self, **values: np.ndarray | float) -> np.ndarray | dict[str, np.ndarray]:
        self.set(**values)
        return self.evaluate()

    def map(self, **arrays: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
        """Evaluate for a batch: each input array has a leading batch axis (same length)."""
        n = len(next(iter(arrays.values())))
        rows = [self(**{k: v[i] for k, v in arrays.items()}) for i in range(n)]
        if self._single:
            return np.array(rows)
        return {k: np.array([r[k] for r in rows]) for k in self._compiled}
