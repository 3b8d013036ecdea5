"""Off-screen rendering with ParaView's ``pvbatch``: under ``xvfb-run`` on an X display of its own.

``xvfb-run -a`` takes the first display from :99 on whose lock file is missing, and fails with "bad
X server connection" when an Xvfb left by an earlier run still serves that number without its lock
file, or when several start at once. :func:`run_offscreen` picks a display with neither a lock file
nor a socket, and retries on another one after a pause when pvbatch could not open its window.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

#: what pvbatch prints when the X server was not ready for its window
X_NOT_READY = ("CreateAWindow", "bad X server connection")


def free_display(start: int) -> int:
    """The first X display number from ``start`` with neither a lock file nor a socket."""
    n = start
    while Path(f"/tmp/.X{n}-lock").exists() or Path(f"/tmp/.X11-unix/X{n}").exists():
        n += 1
    return n


def run_offscreen(cmd: list[str], attempts: int = 4, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``cmd`` (a pvbatch command line) with its output captured: as it is where there is a display
    (``DISPLAY``) or no ``xvfb-run``, else under ``xvfb-run -n N`` on a free display, tried up to
    ``attempts`` times, each on another display after a pause, while the X server was not ready."""
    xvfb = None if os.environ.get("DISPLAY") else shutil.which("xvfb-run")
    r: subprocess.CompletedProcess[str] = subprocess.CompletedProcess(cmd, 1)
    for attempt in range(attempts):
        display = free_display(100 + (os.getpid() + 37 * attempt) % 400)
        full = ([xvfb, "-n", str(display)] if xvfb else []) + cmd
        r = subprocess.run(full, capture_output=True, text=True, timeout=timeout)
        if r.returncode == 0 or not any(m in r.stderr for m in X_NOT_READY):
            break
        time.sleep(1.0 + attempt)
    return r
