"""PETSc options of one problem, under its own prefix, present in PETSc's global database only while used.

PETSc objects read their options from the process-wide options database, and some of them only
when they are set up: the MUMPS factor and the fieldsplit sub-solvers are created during the first
solve, not by ``setFromOptions``. So a problem's options are inserted under its unique prefix
(``epimech_<n>_``) for ``setFromOptions`` and for every solve, and removed afterwards
(:meth:`ScopedOptions.inserted`): between solves and after any number of problems the database is
as it was before (an entry that was already there under the same name is restored).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from petsc4py import PETSc

_serial = itertools.count()


def unique_prefix(base: str = "epimech") -> str:
    """``<base>_<n>_`` with n new in this process."""
    return f"{base}_{next(_serial)}_"


class ScopedOptions:
    """A problem's options (keys without prefix) and the prefix they are inserted under."""

    def __init__(self, options: Mapping[str, Any], prefix: str | None = None) -> None:
        self.prefix = prefix if prefix is not None else unique_prefix()
        self.options = dict(options)

    @contextmanager
    def inserted(self) -> Iterator[None]:
        """The options in the global database under the prefix for the duration of the block."""
        db = PETSc.Options()
        names = [f"{self.prefix}{k}" for k in self.options]
        saved = {n: db.getString(n) for n in names if db.hasName(n)}
        for n, val in zip(names, self.options.values(), strict=True):
            db[n] = val
        try:
            yield
        finally:
            for n in names:
                db.delValue(n)
            for n, val in saved.items():
                db[n] = val
