"""Numerical evaluation of the physics layer's UFL expressions at given tensor values.

The uniform-field path, the stability analysis and the vertex-model comparison
evaluate exactly the UFL code the finite-element forms use: inputs become ``ufl.Constant`` s on an
abstract triangle domain (a ``ufl.Mesh``, no dolfinx mesh), the expression is compiled once by FFCx
(``dolfinx.jit``, cached on disk) and its generated ``tabulate_tensor_float64`` is called through
cffi with the inputs packed as the compiled code expects them: an evaluation builds no mesh and
assembles no form. No formula is retyped in numpy.

A batch of points (:meth:`PointwiseExpression.batch`) packs one row of constants per point and
calls the same compiled kernel for every row from a small C loop (compiled once by cffi into the
FFCx cache, :func:`_batch_loop`), so N evaluations are one Python call and N kernel calls.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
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
_CELL_FLAT = _CELL.ravel().copy()


_LOOP_SOURCE = """
#include <math.h>
#include <stdint.h>
#include <string.h>
typedef void (epimech_kernel)(double*, const double*, const double*, const double*, const int*,
                              const uint8_t*, void*);

void epimech_tabulate_rows(uintptr_t kernel, int n, double* A, int na, const double* c, int nc,
                           const double* x)
{
  epimech_kernel* k = (epimech_kernel*)kernel;
  memset(A, 0, sizeof(double) * (size_t)n * (size_t)na);
  for (int i = 0; i < n; ++i)
    k(A + (size_t)i * na, NULL, c + (size_t)i * nc, x, NULL, NULL, NULL);
}

/* Solve J du = b in place (b <- du) by Gaussian elimination with partial pivoting (the first
   largest |pivot|, as LAPACK's getrf); returns 1 at an exactly zero pivot (singular). */
static int epimech_solve(int n, double* J, double* b)
{
  for (int k = 0; k < n; ++k) {
    int p = k;
    for (int i = k + 1; i < n; ++i)
      if (fabs(J[i * n + k]) > fabs(J[p * n + k])) p = i;
    if (J[p * n + k] == 0.0) return 1;
    if (p != k) {
      for (int j = 0; j < n; ++j) { double t = J[k * n + j]; J[k * n + j] = J[p * n + j]; J[p * n + j] = t; }
      double t = b[k]; b[k] = b[p]; b[p] = t;
    }
    for (int i = k + 1; i < n; ++i) {
      double f = J[i * n + k] / J[k * n + k];
      for (int j = k + 1; j < n; ++j) J[i * n + j] -= f * J[k * n + j];
      b[i] -= f * b[k];
    }
  }
  for (int i = n - 1; i >= 0; --i) {
    double s = b[i];
    for (int j = i + 1; j < n; ++j) s -= J[i * n + j] * b[j];
    b[i] = s / J[i * n + i];
  }
  return 0;
}

/* Newton on the rows ``rows`` of c (row stride nc): the kernel packs [R (n), dR/du (n x n,
   row-major)] of the unknown u, which the row's constants hold at uoff. Stops when
   max|du| <= rtol max|u| (reason 0; ok = u finite), at a non-finite R (1), at a singular J (2)
   or after maxit iterations (3). */
void epimech_newton_rows(uintptr_t kernel, int npts, const int* rows, double* c, int nc, int uoff,
                         int n, const double* x, double rtol, int maxit, double* A, int* its,
                         int* reason, int* ok)
{
  epimech_kernel* k = (epimech_kernel*)kernel;
  for (int q = 0; q < npts; ++q) {
    double* cq = c + (size_t)rows[q] * nc;
    double* u = cq + uoff;
    its[q] = maxit; reason[q] = 3; ok[q] = 0;
    for (int it = 1; it <= maxit; ++it) {
      memset(A, 0, sizeof(double) * (size_t)(n + n * n));
      k(A, NULL, cq, x, NULL, NULL, NULL);
      int finite = 1;
      for (int i = 0; i < n; ++i) if (!isfinite(A[i])) finite = 0;
      if (!finite) { its[q] = it; reason[q] = 1; break; }
      for (int i = 0; i < n; ++i) A[i] = -A[i];
      if (epimech_solve(n, A + n, A)) { its[q] = it; reason[q] = 2; break; }
      double mdu = 0.0, mu = 0.0; int bad = 0, fin = 1;
      for (int i = 0; i < n; ++i) {
        u[i] += A[i];
        if (isnan(A[i]) || isnan(u[i])) bad = 1;
        if (!isfinite(u[i])) fin = 0;
        mdu = fmax(mdu, fabs(A[i]));
        mu = fmax(mu, fabs(u[i]));
      }
      if (!bad && mdu <= rtol * fmax(mu, 1e-300)) { its[q] = it; reason[q] = 0; ok[q] = fin; break; }
    }
  }
}
"""
_LOOP_DECL = """
void epimech_tabulate_rows(uintptr_t kernel, int n, double* A, int na, const double* c, int nc, const double* x);
void epimech_newton_rows(uintptr_t kernel, int npts, const int* rows, double* c, int nc, int uoff, int n,
                         const double* x, double rtol, int maxit, double* A, int* its, int* reason, int* ok);
"""
#: Outcomes of :meth:`PointBatch.newton`, per point.
NEWTON_OUTCOMES = ("converged", "nan", "singular", "max_it")


@functools.cache
def _batch_loop() -> Any:
    """The C loop that calls one kernel for each row of a batch (cffi, compiled once into the FFCx cache
    with FFCx's own protocol: exclusive .c file, then a .c.cached marker other processes wait for)."""
    import cffi  # type: ignore[import-untyped]

    from ffcx.codegeneration.jit import _load_objects, get_cached_module

    opts = dolfinx.jit.get_options()
    name = "epimech_rows_" + hashlib.sha1((_LOOP_SOURCE + _LOOP_DECL).encode()).hexdigest()[:16]
    cache = opts["cache_dir"]
    _, module = get_cached_module(name, ["epimech_tabulate_rows"], cache, opts["timeout"])
    if module is None:
        builder = cffi.FFI()
        builder.set_source(name, _LOOP_SOURCE, extra_compile_args=["-O2", "-std=c17"])
        builder.cdef(_LOOP_DECL)
        with contextlib.redirect_stdout(io.StringIO()):  # cffi reports the files it generates
            builder.compile(tmpdir=str(cache))
        (cache / f"{name}.c.cached").write_text("compiled\n")
        _, module = _load_objects(cache, name, ["epimech_tabulate_rows"])
    return module


def _domain() -> ufl.Mesh:
    return ufl.Mesh(basix.ufl.element("Lagrange", "triangle", 1, shape=(2,)))


class _Compiled:
    """One expression compiled by FFCx, with its constants packed in the order the kernel reads them."""

    def __init__(self, e: Expr, inputs: Mapping[str, ufl.Constant], jit_options: dict | None) -> None:
        e = canonical(e)
        self.expr = e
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
        self.order: list[ufl.Constant] = list(order)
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
        self.address = int(ffi.cast("uintptr_t", self._kernel))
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

    def rows(self, packed: np.ndarray) -> np.ndarray:
        """The expression for every row of ``packed`` (rows of constants in this kernel's order): (N, size)."""
        n = packed.shape[0]
        out = np.empty((n, self.values.size))
        if n:
            loop = _batch_loop()
            ffi = loop.ffi
            loop.lib.epimech_tabulate_rows(
                self.address,
                n,
                ffi.from_buffer("double[]", out),
                self.values.size,
                ffi.from_buffer("double[]", packed) if packed.shape[1] else ffi.NULL,
                packed.shape[1],
                ffi.from_buffer("double[]", _CELL_FLAT),
            )
        return out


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
        """Evaluate for a batch: each input array has a leading batch axis (same length); the other
        inputs keep the values last given to :meth:`set` (or a call), for every point."""
        n = len(next(iter(arrays.values())))
        batch = self.batch(n)
        batch.set(**{name: views[0].copy() for name, views in self._views.items() if views and name not in arrays})
        batch.set(**arrays)
        res = {k: batch.evaluate(k) for k in self._compiled}
        return res["_"] if self._single else res

    def batch(self, n: int, primary: str | None = None) -> PointBatch:
        """``n`` points of this expression: inputs with a leading point axis, evaluated in one call
        (``primary``: the expression that reads them in place, e.g. the one Newton solves)."""
        return PointBatch(self, n, primary)


class PointBatch:
    """The inputs of N points as one (N, columns) array, laid out so that each row starts with the
    constants of the ``primary`` expression in its kernel's packing order (the rest follow): that
    kernel reads the rows in place; the others get them gathered. Each expression is evaluated for
    all (or some) points by one call of its compiled kernel over the rows."""

    def __init__(self, expr: PointwiseExpression, n: int, primary: str | None = None) -> None:
        self.n = n
        self._compiled = expr._compiled
        primary = primary or next(iter(self._compiled))
        constant_name = {c: name for name, c in expr.constants.items()}
        first = [constant_name[c] for c in self._compiled[primary].order]
        names = first + [k for k in expr.constants if k not in first]
        self.columns: dict[str, slice] = {}
        self.shapes: dict[str, tuple[int, ...]] = {}
        start = 0
        for name in names:
            shape = tuple(expr.constants[name].ufl_shape)
            size = int(np.prod(shape))
            self.columns[name] = slice(start, start + size)
            self.shapes[name] = shape
            start += size
        self.inputs = np.zeros((n, max(start, 1)))
        self.primary = primary
        self._order = {}  # each kernel's columns of ``inputs``, in its packing order
        for k, comp in self._compiled.items():
            order = [constant_name[c] for c in comp.order]
            cols = [np.arange(self.columns[m].start, self.columns[m].stop) for m in order]
            self._order[k] = np.concatenate(cols) if cols else np.zeros(0, dtype=int)
        self._loop = _batch_loop()
        ffi = self._loop.ffi
        self._its, self._outcome, self._ok = (np.zeros(n, dtype=np.intc) for _ in range(3))
        self._ptrs = {
            "inputs": ffi.from_buffer("double[]", self.inputs),
            "cell": ffi.from_buffer("double[]", _CELL_FLAT),
            "its": ffi.from_buffer("int[]", self._its),
            "outcome": ffi.from_buffer("int[]", self._outcome),
            "ok": ffi.from_buffer("int[]", self._ok),
        }

    def set(self, rows: Any = slice(None), **values: Any) -> None:
        """Set inputs for the points ``rows`` (default all); a value broadcasts over the points."""
        for name, v in values.items():
            if name not in self.columns:
                raise KeyError(f"{name!r} is not an input (inputs: {sorted(self.columns)})")
            a = np.asarray(v, dtype=float)
            self.inputs[rows, self.columns[name]] = a.reshape(a.shape[: a.ndim - len(self.shapes[name])] + (-1,))

    def get(self, name: str, rows: Any = slice(None)) -> np.ndarray:
        """The input ``name`` of the points ``rows``: (points, *shape)."""
        v = self.inputs[rows, self.columns[name]]
        return v.reshape(v.shape[:-1] + self.shapes[name])

    def evaluate(self, part: str = "_", rows: Any = slice(None), inputs: np.ndarray | None = None) -> np.ndarray:
        """The named expression (``"_"`` for a single one) at the points ``rows`` (default all), or
        for the rows of ``inputs`` (an array laid out as :attr:`inputs`): (points, *shape)."""
        comp = self._compiled[part]
        src = self.inputs[rows] if inputs is None else inputs
        packed = np.ascontiguousarray(src[:, self._order[part]])
        return comp.rows(packed).reshape((packed.shape[0],) + comp.shape)

    def newton(
        self, unknown: str, rows: np.ndarray, rtol: float, max_iterations: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Newton's method at the points ``rows`` on the primary expression, which packs
        [R, dR/du row by row] of the input ``unknown`` u (shape (n,)), from the u set: each point
        iterates until max|du| <= rtol max|u| or fails. Updates u in place; returns (ok,
        iterations, outcome) per point, outcome an index into :data:`NEWTON_OUTCOMES`."""
        comp = self._compiled[self.primary]
        (n,) = self.shapes[unknown]
        if comp.shape != (n + n * n,):
            raise ValueError(f"'{self.primary}' must pack R ({n}) and its Jacobian ({n} x {n})")
        idx = np.ascontiguousarray(rows, dtype=np.intc)
        m = idx.size
        if m:
            ffi, ptr = self._loop.ffi, self._ptrs
            work = np.empty(n + n * n)
            self._loop.lib.epimech_newton_rows(
                comp.address,
                m,
                ffi.from_buffer("int[]", idx),
                ptr["inputs"],
                self.inputs.shape[1],
                self.columns[unknown].start,
                n,
                ptr["cell"],
                rtol,
                max_iterations,
                ffi.from_buffer("double[]", work),
                ptr["its"],
                ptr["outcome"],
                ptr["ok"],
            )
        return self._ok[:m].astype(bool), self._its[:m].copy(), self._outcome[:m].copy()
