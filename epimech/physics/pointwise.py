"""Numerical evaluation of the physics layer's UFL expressions at given tensor values.

The homogeneous (uniform-field) path, the stability analysis and the vertex-model comparison
evaluate exactly the UFL code the finite-element forms use: inputs become ``ufl.Constant`` s on an
abstract triangle domain (a ``ufl.Mesh``, no dolfinx mesh), the expression is compiled once by FFCx
(``dolfinx.jit``, cached on disk) and its generated ``tabulate_tensor_float64`` is called through
cffi with the inputs packed as the compiled code expects them, in ~10 microseconds. No formula is
retyped in numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from epimech import _dolfinx  # bootstrap: before dolfinx, petsc4py, mpi4py
from epimech.physics.labels import canonical
from epimech.physics.tensors import Expr

import basix.ufl
import dolfinx.jit
import ufl
from mpi4py import MPI

Build = Callable[[Mapping[str, Any]], "Expr | Mapping[str, Expr]"]

# The evaluation point (barycentre) and the cell (the reference triangle, 3D-padded as FFCx expects
# coordinate dofs); the physics expressions do not depend on either.
_POINT = np.array([[1.0 / 3.0, 1.0 / 3.0]])
_CELL = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _domain() -> ufl.Mesh:
    return ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))


class _Compiled:
    """One expression compiled by FFCx, with its constants packed in the order the kernel reads them."""

    def __init__(self, e: Expr, inputs: Mapping[str, ufl.Constant], jit_options: dict | None) -> None:
        e = canonical(e)
        self.shape: tuple[int, ...] = e.ufl_shape
        ufcx, module, _ = dolfinx.jit.ffcx_jit(
            MPI.COMM_SELF,
            (e, _POINT),
            form_compiler_options={"scalar_type": np.float64},
            jit_options=jit_options,
        )
        if ufcx.num_coefficients or ufcx.rank:
            raise ValueError("a pointwise expression takes constants only (no functions, no arguments)")
        names = {c: name for name, c in inputs.items()}
        order = ufl.algorithms.analysis.extract_constants(e)  # FFCx's packing order (offsets in sequence)
        if any(c not in names for c in order):
            raise ValueError("a pointwise expression may use only the constants it is given as inputs")
        self.packed = np.zeros(sum(int(np.prod(c.ufl_shape)) for c in order))
        self.views: dict[str, np.ndarray] = {}
        offset = 0
        for c in order:
            size = int(np.prod(c.ufl_shape))
            self.views[names[c]] = self.packed[offset : offset + size].reshape(c.ufl_shape)
            offset += size
        self.values = np.zeros(int(np.prod(self.shape)))
        ffi = module.ffi
        self._keep = (module, ufcx)  # the kernel lives as long as its module
        self._kernel = ufcx.tabulate_tensor_float64
        self._args = (
            ffi.from_buffer("double[]", self.values),
            ffi.NULL,
            ffi.from_buffer("double[]", self.packed) if self.packed.size else ffi.NULL,
            ffi.from_buffer("double[]", _CELL.ravel().copy()),
            ffi.NULL,
            ffi.NULL,
            ffi.NULL,
        )

    def __call__(self) -> np.ndarray:
        self.values[...] = 0.0  # the kernel accumulates into its output
        self._kernel(*self._args)
        return self.values.reshape(self.shape).copy()


class PointwiseExpression:
    """UFL expression(s) of named constant inputs, compiled once and evaluated for numbers.

    ``build`` receives a mapping name -> ``ufl.Constant`` of the shapes in ``inputs`` and returns
    one expression or a mapping of named expressions. Calling the object with numbers for every
    input returns a numpy array (or a dict of arrays) of the expression's shape.
    """

    def __init__(self, build: Build, inputs: Mapping[str, tuple[int, ...]], jit_options: dict | None = None) -> None:
        domain = _domain()
        self.constants = {name: ufl.Constant(domain, shape=tuple(shape)) for name, shape in inputs.items()}
        out = build(self.constants)
        self._single = not isinstance(out, Mapping)
        exprs = {"_": out} if self._single else dict(out)
        self._compiled = {k: _Compiled(e, self.constants, jit_options) for k, e in exprs.items()}
        self._views: dict[str, list[np.ndarray]] = {name: [] for name in inputs}
        for c in self._compiled.values():
            for name, view in c.views.items():
                self._views[name].append(view)

    def set(self, **values: np.ndarray | float) -> None:
        for name, v in values.items():
            if name not in self._views:
                raise KeyError(f"{name!r} is not an input (inputs: {sorted(self._views)})")
            for view in self._views[name]:
                view[...] = v

    def evaluate(self) -> np.ndarray | dict[str, np.ndarray]:
        res = {k: c() for k, c in self._compiled.items()}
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
