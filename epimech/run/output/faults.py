"""Output faults during a run: a directory that becomes unwritable, a disk that fills up.

The time loop (:mod:`epimech.run.stepping.loop`) makes every write of a running run (run.json, series.h5
rows, fields.xdmf outputs) through an :class:`OutputGuard`. A write that fails with an ``OSError``
(or the ``RuntimeError`` DOLFINx raises for a failed HDF5 write) is recorded; the loop calls
:meth:`OutputGuard.check` once per step (collective), and every rank then stops with the same
:class:`OutputFault`, which names the file, the time, the OS error, and the last checkpoint to
resume from. Each writer keeps what it wrote before readable: series.h5 rows are appended to a file
that is closed after each write, each fields output is its own file pair indexed by an atomically
replaced fields.xdmf, and run.json and the checkpoint are written to a temporary file and renamed.
A run that stops this way writes nothing more (its last checkpoint is not overwritten by a
partial one).
"""

from __future__ import annotations

import errno
import logging
import os
import resource
from collections.abc import Callable
from pathlib import Path
from typing import Any

from epimech.run.output.writers import OutputError

from mpi4py import MPI

log = logging.getLogger(__name__)

#: What to do about an OS error, by errno.
REMEDIES = {
    errno.ENOSPC: "free disk space",
    errno.EDQUOT: "free space within the disk quota",
    errno.EFBIG: "raise the file size limit (ulimit -f)",
    errno.EACCES: "make the directory writable",
    errno.EPERM: "make the directory writable",
    errno.EROFS: "remount the file system read-write",
}


#: Free space an output needs at least (bytes), and its multiple of the largest earlier output file.
MIN_ROOM = 1 << 20
ROOM_FACTOR = 2


def check_room(directory: Path, earlier: Path | None = None) -> None:
    """Raise OSError (ENOSPC, EFBIG) when the disk of ``directory`` has less free space than an output
    needs (``ROOM_FACTOR`` x the largest file in ``earlier``, at least ``MIN_ROOM``), or that file
    would exceed the file size limit. For writers whose HDF5 cannot be made to fail cleanly (DOLFINx's
    XDMF: an HDF5 write that fails leaves the library unable to close the file, and the process
    aborts at exit); a disk that fills faster than this is still a named stop."""
    sizes = [f.stat().st_size for f in earlier.glob("*.h5")] if earlier is not None and earlier.is_dir() else []
    largest = max(sizes, default=0)
    st = os.statvfs(directory)
    free = st.f_bavail * st.f_frsize
    need = max(MIN_ROOM, ROOM_FACTOR * largest)
    if st.f_blocks > 0 and free < need:  # (a file system that reports no size at all is not judged)
        raise OSError(errno.ENOSPC, f"No space left on device ({free} bytes free, an output needs ~{need})")
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if soft != resource.RLIM_INFINITY and largest > soft // ROOM_FACTOR:
        raise OSError(errno.EFBIG, f"File too large (an output file of ~{largest} bytes, the limit is {soft})")


class OutputFault(OutputError):
    """An output of a running run could not be written; the message names the file, the time and the
    error, and says where to resume from."""


def describe(e: BaseException) -> str:
    """The OS error's text and what to do about it."""
    remedy = REMEDIES.get(getattr(e, "errno", None) or -1)
    return f"{e}" + (f" ({remedy})" if remedy else "")


class OutputGuard:
    """The writes of one run into ``out``: :meth:`write` records the first failure, :meth:`check`
    raises it on every rank of ``comm``."""

    def __init__(self, out: Path, comm: MPI.Comm, restartable: bool) -> None:
        self.out = out
        self.comm = comm
        self.restartable = restartable
        self.fault: str | None = None  # this rank's first failed write
        self.stopped = False  # set on every rank by the check that found a failure
        self.last_checkpoint: tuple[float, int] | None = None  # (t, step) of the last checkpoint written

    def write(self, what: str, write: Callable[..., Any], *args: Any) -> None:
        """``write(*args)``; a failure is recorded (``what``: the file, e.g. 'series.h5'), not raised.
        Until :meth:`check` the writes go on (a collective one must be entered by every rank); after
        the check that found a failure nothing more is written: the outputs stay as they were."""
        if self.stopped:
            return
        try:
            write(*args)
        except OSError as e:
            self.fault = self.fault or f"cannot write {what}: {describe(e)}"
        except RuntimeError as e:  # DOLFINx/HDF5 report a failed file write as RuntimeError
            text = str(e).strip()
            text = text.splitlines()[-1] if text else repr(e)
            self.fault = self.fault or f"cannot write {what}: {text} (a full disk, a file size limit or permissions)"

    def failed(self) -> str | None:
        """The first recorded failure of any rank (collective), or None."""
        comm = self.comm
        owner = comm.allreduce(comm.rank if self.fault is not None else comm.size, op=MPI.MIN)
        if owner == comm.size:
            return None
        return comm.bcast(self.fault, root=owner)

    def check(self, t: float, step: int) -> None:
        """Raise :class:`OutputFault` on every rank if a write failed on any (collective)."""
        fault = self.failed()
        if fault is None:
            return
        self.fault, self.stopped = self.fault or fault, True  # every rank now stops writing
        raise OutputFault(self.message(fault, t, step))

    def message(self, fault: str, t: float, step: int) -> str:
        where = f"{fault} in '{self.out}' at t = {t:.6g} (step {step})"
        if self.last_checkpoint is None:
            kept = "the outputs written before are kept; there is no checkpoint to resume from"
        elif not self.restartable:
            kept = "the outputs written before are kept"
        else:
            tc, sc = self.last_checkpoint
            kept = (
                f"the outputs written before are kept, and the checkpoint at t = {tc:.6g} (step {sc}): "
                f"resume with: epimech run --restart {self.out}"
            )
        return f"{where}; the run stopped: {kept}"
