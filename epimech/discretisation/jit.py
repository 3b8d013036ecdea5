"""Compiled UFL expressions whose JIT signature is stable within a process.

The elastic stress is ``ufl.diff`` of F with respect to ``ufl.variable(M)`` (Eq. A3), and a
``Variable`` carries a ``Label`` with a process-wide counter. FFCx hashes a form with its labels
renumbered but hashes an expression with their raw counts, so every new model in the same process
(a sweep, a figure script running several scenes, the test suite) produced a new signature and
recompiled its expressions. :func:`expression` first renumbers the labels in the order they occur:
the same scene then always gives the same signature and hits the FFCx cache.

:func:`repair_cache` finds the entries of that cache that a killed compile leaves broken (a
truncated or missing compiled module, a compile that never finished, which FFCx would wait for and
time out on) and removes them with a warning, so that they are compiled again; the run layer calls
it before a run builds its forms, and once more when building fails on such an entry.
"""

from __future__ import annotations

import importlib.machinery
import logging
import struct
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from epimech import _dolfinx  # noqa: F401
from epimech.physics.labels import canonical
from epimech.physics.tensors import Expr

import dolfinx
import dolfinx.jit
from mpi4py import MPI

log = logging.getLogger(__name__)


def expression(e: Expr, points: np.ndarray, **kwargs: Any) -> dolfinx.fem.Expression:
    """``dolfinx.fem.Expression`` of :func:`canonical` ``(e)`` at the reference ``points``."""
    return dolfinx.fem.Expression(canonical(e), points, **kwargs)


# --- the FFCx cache: entries left broken by a killed compile ----------------------------------

#: An entry whose compile has not finished and whose files have not changed for this long (s) was
#: left by a compile that was killed; younger, it may belong to a compile running elsewhere.
STALE_AGE = 120.0

#: What a broken cache entry makes FFCx/DOLFINx raise (in the exception's text).
CACHE_FAILURES = (
    "JIT compilation timed out",  # a lock (.c) without its ready marker (.c.cached)
    "Unable to find JIT module",  # a ready marker without its .so
    "libffcx_",  # an import of a truncated or corrupt .so names it
    "JIT compilation failed on rank 0",  # the same, on the other ranks of a parallel run
    "JIT cache load failed",
)


def cache_directory(jit_options: dict | None = None) -> Path:
    """The FFCx/DOLFINx JIT cache directory (``dolfinx.jit`` options: XDG_CACHE_HOME, json files)."""
    return Path(dolfinx.jit.get_options(jit_options)["cache_dir"])


def _elf_problem(so: Path) -> str | None:
    """Why the shared object ``so`` cannot be loaded (missing, empty, not ELF, truncated), or None."""
    try:
        size = so.stat().st_size
        with open(so, "rb") as f:
            head = f.read(64)
    except OSError as e:
        return f"its {so.name} cannot be read ({e.strerror})"
    if size == 0:
        return f"its {so.name} is empty"
    if sys.platform.startswith("linux"):
        if head[:4] != b"\x7fELF" or len(head) < 64:
            return f"its {so.name} is not a shared object"
        order = "<" if head[5] == 1 else ">"
        if head[4] == 2:  # 64-bit: e_shoff at 0x28, e_shentsize, e_shnum at 0x3A
            shoff, (shentsize, shnum) = (
                struct.unpack_from(order + "Q", head, 0x28)[0],
                struct.unpack_from(order + "HH", head, 0x3A),
            )
        else:
            shoff, (shentsize, shnum) = (
                struct.unpack_from(order + "I", head, 0x20)[0],
                struct.unpack_from(order + "HH", head, 0x2E),
            )
        if shoff + shentsize * shnum > size:
            return f"its {so.name} is truncated ({size} bytes, its section table ends at {shoff + shentsize * shnum})"
    return None


def _entry_problem(directory: Path, module: str, files: list[Path], stale_after: float, now: float) -> str | None:
    """Why the cache entry ``module`` (its ``files``) is broken, or None (complete, or maybe compiling)."""
    names = {f.name for f in files}
    so = next((directory / (module + s) for s in importlib.machinery.EXTENSION_SUFFIXES if module + s in names), None)
    if module + ".c.cached" in names:
        if module + ".c" not in names:
            return "its source (.c) was removed: FFCx would compile it again and fail on the existing ready marker"
        return _elf_problem(so) if so is not None else "its compiled module (.so) is missing"
    if module + ".c" not in names:
        return None  # a failed compile (.c.failed) or leftovers: FFCx compiles afresh
    age = now - max(f.stat().st_mtime for f in files)
    if age > stale_after:
        return f"its compile did not finish (no change for {age:.0f} s: the compiling process was killed?)"
    return None


def repair_cache(
    directory: Path | None = None, *, stale_after: float = STALE_AGE, comm: MPI.Comm = MPI.COMM_SELF
) -> list[str]:
    """Remove the broken entries of the FFCx cache (``directory``, default :func:`cache_directory`), so
    that FFCx compiles them again: a compiled module that is missing, empty or truncated (a compile or
    copy killed half-way), a ready marker without its source, and a compile that stopped more than
    ``stale_after`` seconds ago without finishing (FFCx would wait for it and time out). Each is
    logged as a warning; returns the warnings. Rank 0 of ``comm`` does it, the others wait."""
    found: list[str] = []
    if comm.rank == 0:
        directory = directory or cache_directory()
        entries: dict[str, list[Path]] = {}
        for f in directory.glob("libffcx_*") if directory.is_dir() else ():
            entries.setdefault(f.name.split(".", 1)[0], []).append(f)
        now = time.time()
        for module, files in sorted(entries.items()):
            try:
                why = _entry_problem(directory, module, files, stale_after, now)
            except FileNotFoundError:  # removed meanwhile (another process repairs or compiles it)
                continue
            if why is None:
                continue
            for f in files:
                if not f.name.endswith(".c.failed"):
                    f.unlink(missing_ok=True)
            found.append(f"FFCx cache entry {directory / module} was broken ({why}); removed, it is compiled again")
            log.warning("%s", found[-1])
    return comm.bcast(found, root=0)


def is_cache_failure(e: BaseException) -> bool:
    """Whether ``e`` is what a broken FFCx cache entry makes the JIT raise."""
    return isinstance(e, (TimeoutError, ImportError, RuntimeError, OSError)) and any(
        s in str(e) for s in CACHE_FAILURES
    )
