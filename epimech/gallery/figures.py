"""The paper figures the project reproduces: registry (figure -> demo script) and the gallery runner.

Every figure demo is a script ``demos/<name>.py [--out DIR] [--quick]`` that writes PNG(s) and the
plotted data (JSON/CSV) into DIR (default ``results/figures``). ``epimech figures`` runs the requested
ones as subprocesses (under ``mpiexec -n N`` for the PDE-based ones); a registered script that is not
in the demos directory is reported as "not available", not an error. The demos directory is
``demos/`` of the current directory (a checkout) unless given; the committed gallery
(``docs/figures``) is written only when asked for (``--gallery`` or ``--out docs/figures``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from epimech.errors import EpimechError


class FigureError(EpimechError, ValueError):
    """An unknown figure id, or a gallery request that cannot be run."""


@dataclass(frozen=True)
class FigureDemo:
    """One demo script and the paper panels it draws."""

    key: str  # how the gallery names the group, e.g. "2c-e"
    panels: tuple[str, ...]  # panel ids accepted by --only, e.g. ("2c", "2d", "2e")
    script: str  # file name under demos/
    mpi: bool  # PDE-based: run under mpiexec -n N
    statement: str  # one line: what it shows
    owner: str = ""  # where it comes from (issue)
    outputs: tuple[str, ...] = ()  # files it writes into DIR (checked after the run when given)


#: Every paper figure the project reproduces, in the paper's order.
GALLERY: tuple[FigureDemo, ...] = (
    FigureDemo(
        "2a,b",
        ("2a", "2b"),
        "fig2ab_vertex_stress.py",
        False,
        "coarse-grained stress from M vs the vertex-model (CVM) stress, kappa0/(K A0) = 0.04",
        "issue 7",
        ("fig2ab_vertex_stress.png", "fig2ab_vertex_stress.json", "fig2ab_vertex_stress.csv"),
    ),
    FigureDemo(
        "2c-e",
        ("2c", "2d", "2e"),
        "fig2cde_energy_landscape.py",
        False,
        "energy per cell f(A) at c = 0, energy density F(c) at fixed A, ground-state phase diagram",
        "issue 8",
        ("fig2c.png", "fig2c.json", "fig2d.png", "fig2d.json", "fig2e.png", "fig2e.json"),
    ),
    FigureDemo(
        "3b",
        ("3b",),
        "fig3_stretch_relaxation.py",
        True,
        "cell anisotropy c(t) during a uniaxial stretch to a = 5 and the passive relaxation",
        "core",
        ("fig3_stretch_relaxation.png", "fig3_stretch_relaxation.json"),
    ),
    FigureDemo(
        "4b",
        ("4b",),
        "fig4b_phase_diagram.py",
        True,
        "active contraction-elongation: c and d_x v_x against zetaQ dmu and betaQ dmu",
        "issue 3",
        ("fig4b_phase_diagram.png", "fig4b_phase_diagram.csv"),
    ),
    FigureDemo(
        "5b-f",
        ("5b", "5c", "5d", "5e", "5f"),
        "fig5_shear_thinning.py",
        True,
        "shear flow: shear rate, effective viscosity, c and theta against the driving stress",
        "issue 3",
        ("fig5_shear_thinning.png", "fig5_shear_thinning.csv"),
    ),
    FigureDemo(
        "S1",
        ("S1",),
        "figS1_euler_perimeter.py",
        False,
        "ellipse perimeter: Euler's zero- and second-order formulas vs the exact value, a = 1",
        "issue 8",
        ("figS1.png", "figS1.json"),
    ),
    FigureDemo(
        "S2",
        ("S2",),
        "figS2_vertex_stress.py",
        False,
        "macroscopic vs CVM stress for kappa0/(K A0) = 0.02, 0.04 and three external stresses",
        "issue 7",
        ("figS2_vertex_stress.png", "figS2_vertex_stress.json", "figS2_vertex_stress.csv"),
    ),
    FigureDemo(
        "S3",
        ("S3",),
        "figS3_shear_thinning.py",
        True,
        "shear thinning: eta_eff - eta_eff^inf against the shear rate (log-log, slope -2)",
        "issue 3",
        ("figS3_shear_thinning.png", "figS3_shear_thinning.json"),
    ),
)


#: Where figures go unless told (relative to the current directory; not committed).
DEFAULT_OUT = Path("results") / "figures"
#: The committed gallery of a checkout (relative to its root), written only when asked for.
GALLERY_DIR = Path("docs") / "figures"
#: Where the demo scripts are (relative to the current directory) unless told.
DEMOS_DIR = Path("demos")


def demos_directory(directory: Path | None = None) -> Path:
    """The directory of the demo scripts: ``directory``, else ``demos/`` of the current directory."""
    found = Path(directory) if directory is not None else Path.cwd() / DEMOS_DIR
    if not found.is_dir():
        hint = "--demos DIR" if directory is not None else "run from the checkout's root or give --demos DIR"
        raise FigureError(f"no demo scripts: '{found}' is not a directory ({hint})")
    return found


def output_directory(out: Path | None = None, gallery: bool = False) -> Path:
    """Where ``epimech figures`` writes: ``out``, the committed gallery (``gallery``), else results/figures."""
    if gallery and out is not None:
        raise FigureError("--gallery writes into docs/figures: give --gallery or --out, not both")
    if gallery and not GALLERY_DIR.parent.is_dir():
        raise FigureError(f"--gallery: no {GALLERY_DIR.parent}/ in {Path.cwd()} (run from the checkout's root)")
    return (GALLERY_DIR if gallery else out if out is not None else DEFAULT_OUT).resolve()


def _normalise(text: str) -> str:
    return text.strip().upper()


def _expand(token: str) -> list[str]:
    """'2c-e' -> ['2C', '2D', '2E']; '2' -> ['2'] (a whole figure); 'S1' -> ['S1']."""
    m = re.fullmatch(r"(S?\d+)([A-Z])-([A-Z])", token)
    if m:
        lo, hi = ord(m.group(2)), ord(m.group(3))
        if lo > hi:
            raise FigureError(f"--only: empty panel range {token!r}")
        return [m.group(1) + chr(x) for x in range(lo, hi + 1)]
    return [token]


def select(only: str | Sequence[str] | None = None, gallery: Sequence[FigureDemo] = GALLERY) -> list[FigureDemo]:
    """The demos that draw the requested panels, in gallery order.

    ``only``: comma-separated ids: panels ("2c", "S1"), ranges ("5b-f"), whole figures ("2", "5") or
    a letter continuing the previous figure ("2a,b"); case-insensitive. None: every figure. An id no
    demo draws is a :class:`FigureError`.
    """
    if only is None:
        return list(gallery)
    tokens = only.split(",") if isinstance(only, str) else list(only)
    wanted: set[int] = set()
    unknown: list[str] = []
    figure = ""  # the figure number of the previous token: "2a,b" means 2a and 2b
    for raw in tokens:
        token = _normalise(raw)
        if not token:
            continue
        if re.fullmatch(r"[A-Z](-[A-Z])?", token) and figure:
            token = figure + token
        m = re.match(r"S?\d+", token)
        figure = m.group(0) if m else ""
        for tok in _expand(token):
            hits = [
                i
                for i, d in enumerate(gallery)
                if tok in {_normalise(p) for p in d.panels}
                or tok == _normalise(d.key)
                or any(re.fullmatch(re.escape(tok) + r"[A-Z]", _normalise(p)) for p in d.panels)
            ]
            if not hits:
                unknown.append(raw.strip())
            wanted.update(hits)
    if unknown:
        known = ", ".join(p for d in gallery for p in d.panels)
        raise FigureError(f"unknown figure id(s): {', '.join(sorted(set(unknown)))} (known: {known})")
    if not wanted:
        raise FigureError("--only names no figure")
    return [d for i, d in enumerate(gallery) if i in wanted]


def script_path(demo: FigureDemo, directory: Path | None = None) -> Path:
    return demos_directory(directory) / demo.script


def is_available(demo: FigureDemo, directory: Path | None = None) -> bool:
    return script_path(demo, directory).is_file()


def mpiexec() -> str:
    """The MPI launcher next to the interpreter (the venv's), else the one on PATH."""
    local = Path(sys.executable).parent / "mpiexec"
    if local.exists():
        return str(local)
    found = shutil.which("mpiexec")
    if found is None:
        raise FigureError("mpiexec not found (needed for --np > 1)")
    return found


def command(
    demo: FigureDemo, out: Path, quick: bool = False, nprocs: int = 1, directory: Path | None = None
) -> list[str]:
    """``[mpiexec -n N] python demos/<script> --out DIR [--quick]``."""
    cmd = [sys.executable, str(script_path(demo, directory)), "--out", str(out)]
    if quick:
        cmd.append("--quick")
    if demo.mpi and nprocs > 1:
        cmd = [mpiexec(), "-n", str(nprocs), *cmd]
    return cmd


@dataclass
class FigureResult:
    demo: FigureDemo
    status: str  # "ok", "failed", "not available"
    seconds: float = 0.0
    log: Path | None = None
    detail: str = ""
    written: list[str] = field(default_factory=list)


def run_demo(
    demo: FigureDemo, out: Path, quick: bool = False, nprocs: int = 1, directory: Path | None = None
) -> FigureResult:
    """Run one demo; its stdout and stderr go to DIR/logs/<script>.log."""
    if not is_available(demo, directory):
        return FigureResult(demo, "not available", detail=f"{script_path(demo, directory)} does not exist")
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    log = logs / (Path(demo.script).stem + ".log")
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.is_file()}
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "1")
    cmd = command(demo, out, quick, nprocs, directory)
    t0 = time.perf_counter()
    with log.open("w") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env)
    seconds = time.perf_counter() - t0
    written = sorted(p.name for p in out.iterdir() if p.is_file() and before.get(p.name) != p.stat().st_mtime_ns)
    if proc.returncode != 0:
        return FigureResult(demo, "failed", seconds, log, f"exit status {proc.returncode}", written)
    missing = [name for name in demo.outputs if name not in written]
    if missing:
        return FigureResult(demo, "failed", seconds, log, f"did not write {', '.join(missing)}", written)
    return FigureResult(demo, "ok", seconds, log, "", written)


# --- helpers shared by the figure demos ----------------------------------------------------------


def demo_arguments(description: str, argv: Sequence[str] | None = None):
    """Parse ``[--out DIR] [--quick]`` (the demo convention) and create DIR (default results/figures)."""
    import argparse

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default: {DEFAULT_OUT})")
    p.add_argument("--quick", action="store_true", help="coarse version, well under a minute")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def save_png(fig, path: Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure as a compact PNG (the gallery keeps each under 300 kB)."""
    fig.savefig(path, dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    return path


def sweep_rows(scene: Path, overrides: Sequence[str], grid: dict, name: str, comm=None) -> list[dict]:
    """Run a sweep (:mod:`epimech.run.sweep.sweep`) of the scene file ``scene`` in a temporary directory; the
    gathered rows, on every rank (the demos' way to run a parameter grid, also under mpiexec)."""
    import tempfile

    from epimech.run.collective import on_root
    from epimech.run.sweep.sweep import run_sweep
    from epimech.scene.sweep_file import parse_sweep

    from mpi4py import MPI

    comm = comm or MPI.COMM_WORLD
    raw = {"sweep": {"name": name, "scene": str(Path(scene).resolve()), "set": list(overrides)}, "grid": dict(grid)}
    tmp = on_root(comm, lambda: tempfile.mkdtemp(prefix=f"epimech-{name}-"))
    return run_sweep(parse_sweep(raw), Path(tmp) / "sweep", comm, progress=False)


def save_csv(path: Path, columns: dict) -> Path:
    """Columns of equal length as a CSV file with a header line."""
    import numpy as np

    keys = list(columns)
    arr = np.column_stack([np.asarray(columns[k], dtype=float) for k in keys])
    np.savetxt(path, arr, delimiter=",", header=",".join(keys), comments="")
    return path
