"""``epimech stability [SCENE.toml] [--set model.key=value ...] [--near TOL] [--json]``.

Prints the ground-state regime (homogeneous / area-unstable / elongated, paper Fig. 2e) of a scene's
[model] parameters (default: the [model] defaults) for the uniform isotropic state M = M0 I, the
margin to each threshold, and a warning when a margin is below TOL (docs/stability.md).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from epimech.commands import add_set_option
from epimech.console import emit, error

if TYPE_CHECKING:
    from epimech.analysis.stability import StabilityReport


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "stability",
        help="which stability regime a scene's parameters fall in",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("scene", type=Path, nargs="?", default=None, help="scene TOML file (default: no file, the defaults)")
    add_set_option(p)
    p.add_argument(
        "--near",
        type=float,
        default=None,
        metavar="TOL",
        help="warn when |relative margin| < TOL (default: analysis.stability.NEAR_DEFAULT, 0.1)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:+.6g}" if math.isfinite(x) else ("+inf" if x > 0 else "-inf" if x < 0 else "nan")


def format_report(rep: StabilityReport, source: str) -> str:
    lines = [
        f"scene: {source}",
        f"energy: {rep.energy}, {'incompressible' if rep.incompressible else 'compressible'} model; "
        f"uniform isotropic state M = M0 I, cell area A = pi M0 = {rep.A:.6g}",
        f"K = {rep.K:.6g}{' (inert: incompressible)' if rep.incompressible else ''}, A0 = {rep.A0:.6g}, "
        f"gamma0 = {rep.gamma0:.6g}, kappa0 = {rep.kappa0:.6g}",
        f"gamma0_bar = gamma0/(K A^3/2) = {_fmt(rep.gamma0_bar)}, kappa0_bar = kappa0/(K A) = {_fmt(rep.kappa0_bar)}",
        "",
        f"regime: {rep.regime}" + (f" (ground-state anisotropy c* = {rep.c_star:.6g})" if rep.c_star > 0 else ""),
    ]
    for m in (rep.area, rep.shape):
        head = f"{m.name} stability [{m.condition}]: "
        if not m.applicable:
            lines.append(head + m.note)
            continue
        side = "gamma0 < gamma0_c" if m.name == "area" else "gamma0 > gamma0_c"
        state = "stable" if m.stable else "UNSTABLE"
        bar = f" [gamma0_bar_c = {_fmt(m.gamma0_crit / (rep.K * rep.A**1.5))}]" if rep.K > 0 else ""
        lines.append(
            head + f"{state}; needs {side}, gamma0_c = {_fmt(m.gamma0_crit)} (numerical, ufl.diff), "
            f"{_fmt(m.gamma0_crit_closed)} (closed form){bar}; "
            f"curvature {_fmt(m.curvature)}, relative margin {_fmt(m.relative)}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from epimech.analysis.stability import NEAR_DEFAULT, analyse
    from epimech.errors import EpimechError
    from epimech.scene.schema import load_scene

    try:
        near = NEAR_DEFAULT if args.near is None else args.near
        if near < 0:
            raise EpimechError(f"--near {near}: must be >= 0")
        scene = load_scene(args.scene, args.overrides) if args.scene else load_scene(raw={}, overrides=args.overrides)
        rep = analyse(scene.model.as_table(), near=near)
    except EpimechError as e:
        error(e)
        return 2
    source = str(args.scene) if args.scene else "[model] defaults"
    if args.overrides:
        source += " with " + " ".join(f"--set {o}" for o in args.overrides)
    if args.json:
        from epimech.run.output.writers import jsonable

        emit(json.dumps(jsonable({"scene": source, **rep.as_dict()}), indent=2))
    else:
        emit(format_report(rep, source))
    for w in rep.warnings:
        emit(f"epimech: warning: {w}", err=True)
    return 0
