"""What a command is run for, on stdout: its report, JSON, table or the line naming what it wrote;
its one-line errors and warnings on stderr. The only writer to the console in the package.

The library logs through :mod:`logging` (shown on rank 0's stderr by :func:`epimech.cli.console_log`);
a command's result is written here instead, so that it can be piped (``epimech stability --json``,
``python -m epimech.scene > docs/scene.md``, a figure demo's agreement table). A leaf module, like
:mod:`epimech.errors`, that every layer may use.
"""

from __future__ import annotations

import sys


def emit(text: str = "", *, err: bool = False) -> None:
    """``text`` and a newline on stdout (``err``: stderr), flushed."""
    stream = sys.stderr if err else sys.stdout
    stream.write(f"{text}\n")
    stream.flush()


def error(message: object) -> None:
    """``epimech: error: message`` on stderr."""
    emit(f"epimech: error: {message}", err=True)
