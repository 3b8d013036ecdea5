"""The lock of a run directory: one live run writes it at a time.

A run holds ``<out>/run.lock`` from before its first output until it ends: a JSON record of its
owner (host, pid, the process start time, the command, when it took the lock). A second run on the
same ``--out`` (or ``--restart`` of it) refuses while the owner is alive, also with ``--force``,
naming the owner. A lock whose owner is dead (a killed run: the file stays, its process does not) is
broken with a warning. The owner is alive when a process with its pid exists on its host and, where
``/proc`` gives it, started at the recorded time (a reused pid is not the owner). A lock taken on
another host cannot be checked from here: it is refused, naming the file to delete if that run is
gone.

The lock is created with ``O_CREAT | O_EXCL`` (atomic, also on NFS v3+), and taken *before* an
existing directory is emptied (``--force``), so two runs started together on one directory cannot
both go on. Only rank 0 of a run holds it; every rank gets the outcome.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from epimech.run.collective import on_root
from epimech.run.output.writers import OutputError, empty_run_directory, exists_error

from mpi4py import MPI

log = logging.getLogger(__name__)

LOCK_FILE = "run.lock"

#: A lock file that is empty or not JSON is being written by its owner for at most this long (s);
#: older, it is the remains of a run killed while taking it.
PARTIAL_LOCK_AGE = 10.0


class OutputLocked(OutputError):
    """The run directory is being written by another run that is alive."""


def process_start(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot, from /proc; None where unknown)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rsplit(")", 1)[1].split()[19])  # field 22; the name (field 2) may hold spaces


def process_alive(pid: int, start: int | None = None) -> bool:
    """Whether process ``pid`` of this host exists (and, if ``start`` is given and known, started then)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it exists
        pass
    now = process_start(pid)
    return start is None or now is None or now == start


@dataclass(frozen=True)
class Owner:
    """Who holds a lock."""

    host: str
    pid: int
    start: int | None
    command: str
    since: str

    @staticmethod
    def me() -> Owner:
        pid = os.getpid()
        since = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        return Owner(socket.gethostname(), pid, process_start(pid), " ".join(sys.argv), since)

    def alive(self) -> bool | None:
        """True/False on this host; None on another host (cannot be checked)."""
        if self.host != socket.gethostname():
            return None
        return process_alive(self.pid, self.start)

    def __str__(self) -> str:
        return f"pid {self.pid} on {self.host}, since {self.since} ({self.command})"


def read_owner(path: Path) -> Owner | None:
    """The lock's owner; None for a lock file that holds no owner (yet)."""
    try:
        data = json.loads(path.read_text())
        return Owner(**{k: data[k] for k in Owner.__dataclass_fields__})
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _create(path: Path, owner: Owner) -> bool:
    """Create the lock file holding ``owner``; False if it exists."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        json.dump(asdict(owner), f)
    return True


def _stale_reason(path: Path) -> str | None:
    """Why the existing lock ``path`` may be broken (its owner is dead), or None when it may not.
    Raises :class:`OutputLocked` for a live owner or one that cannot be checked."""
    owner = read_owner(path)
    if owner is None:
        try:
            age = time.time() - path.stat().st_mtime
        except FileNotFoundError:
            return "it was just released"
        if age < PARTIAL_LOCK_AGE:
            raise OutputLocked(f"'{path.parent}' is being taken by another run (its lock '{path}' is being written)")
        return f"it holds no owner (a run killed while taking it, {age:.0f} s ago)"
    alive = owner.alive()
    if alive:
        raise OutputLocked(
            f"'{path.parent}' is being written by a live run ({owner}); choose another --out "
            "(--force does not stop a live run: stop it first, e.g. kill -TERM "
            f"{owner.pid}, which leaves a checkpoint)"
        )
    if alive is None:
        raise OutputLocked(
            f"'{path.parent}' is locked by a run on another host ({owner}), which cannot be checked "
            f"from {socket.gethostname()}; if that run is no longer running, delete '{path}'"
        )
    return f"its owner ({owner}) is not running"


def _acquire(directory: Path, owner: Owner) -> Path:
    """Take the lock of ``directory`` (which exists), breaking a dead owner's; raises OutputLocked."""
    path = directory / LOCK_FILE
    for _ in range(3):  # a lock released or broken by someone else in between: try again
        if _create(path, owner):
            return path
        if (why := _stale_reason(path)) is not None:
            log.warning("breaking the lock '%s': %s", path, why)
            path.unlink(missing_ok=True)
    raise OutputLocked(f"'{directory}' is being taken by another run (its lock '{path}' keeps coming back)")


class OutputLock:
    """The lock of run directory ``directory``, held by rank 0 of ``comm`` (see the module doc).

    :meth:`create` makes a fresh run directory (``force``: empty an earlier run's) under the lock,
    :meth:`take` locks an existing one (a restart); :meth:`release` gives it back (idempotent)."""

    def __init__(self, directory: Path, comm: MPI.Comm) -> None:
        self.directory = Path(directory)
        self.comm = comm
        self.path: Path | None = None

    def _collective(self, action: Callable[[], None]) -> None:
        """Run ``action()`` on rank 0; every rank raises what it raised (an OSError as an OutputError)."""

        def guarded() -> None:
            try:
                action()
            except OSError as e:
                raise OutputError(f"cannot use output directory '{self.directory}': {e}") from None

        on_root(self.comm, guarded)

    def create(self, force: bool = False, marker: str = "run.json") -> OutputLock:
        """Create the directory and lock it; an existing one only with ``force`` and never while a live
        run holds it."""

        def action() -> None:
            d = self.directory
            existed = d.exists()
            d.mkdir(parents=True, exist_ok=True)
            if existed and not force:
                if (d / LOCK_FILE).exists():
                    _stale_reason(d / LOCK_FILE)  # a live owner: say so rather than "exists"
                raise exists_error(d)
            self.path = _acquire(d, Owner.me())
            try:
                empty_run_directory(d, marker, keep=(LOCK_FILE,))
            except (OutputError, OSError):
                self._unlink()
                raise

        self._collective(action)
        return self

    def take(self) -> OutputLock:
        """Lock the existing directory (a restart continues in it)."""

        def action() -> None:
            self.path = _acquire(self.directory, Owner.me())

        self._collective(action)
        return self

    def _unlink(self) -> None:
        """Remove the lock file if it is still this process's (never raises: it runs while a run ends)."""
        if self.path is not None:
            owner = read_owner(self.path)
            if owner is not None and owner.pid == os.getpid() and owner.host == socket.gethostname():
                try:
                    self.path.unlink(missing_ok=True)
                except OSError as e:  # an unwritable directory: the next run finds the owner dead
                    log.warning("could not remove the lock '%s': %s", self.path, e)
            self.path = None

    def release(self) -> None:
        if self.comm.rank == 0:
            self._unlink()

    def __enter__(self) -> OutputLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
