"""Input files read once, by rank 0, for every rank of a parallel run.

Every rank of an ``mpirun`` reading the same scene, sweep or fit file itself can read different
bytes: a file written (or edited) while the ranks read it gives one rank a torn copy. The ranks then
build different runs (another ``time.t_end``, another step count) and wait for each other in
different collectives: the run hangs. Or one rank refuses the file while the others go on: they
wait for it forever. :func:`on_root` reads on rank 0 only and hands every rank its result, or the
error it raised, so that every rank has the same input or stops with the same message.
"""

from __future__ import annotations

import pickle
from collections.abc import Callable
from typing import TypeVar

from epimech.errors import EpimechError

from mpi4py import MPI

T = TypeVar("T")


def _portable(e: Exception) -> Exception:
    """``e`` if it survives pickling (to be raised on the other ranks as it is), else an
    :class:`~epimech.errors.EpimechError` (or RuntimeError) with its message."""
    try:
        pickle.loads(pickle.dumps(e))
    except Exception:
        kind = EpimechError if isinstance(e, EpimechError) else RuntimeError
        return kind(str(e))
    return e


def on_root(comm: MPI.Comm, read: Callable[[], T]) -> T:
    """``read()`` on rank 0 of ``comm``; every rank returns its result or raises what it raised
    (collective: call it on every rank). The result crosses MPI pickled: rank 0 pickles it before
    the broadcast, so a result that does not pickle is an error on every rank, not a hang."""
    if comm.size == 1:
        return read()
    payload = b""
    if comm.rank == 0:
        try:
            payload = pickle.dumps((read(), None))
        except Exception as e:  # the other ranks must not wait for a rank that stopped
            payload = pickle.dumps((None, _portable(e)))
    result, error = pickle.loads(comm.bcast(payload, root=0))
    if error is not None:
        raise error
    return result
