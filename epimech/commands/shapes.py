"""``epimech shapes IMAGE [--pixel-size S] [--scene SCENE.toml] [--set ...] [--box B] [--out DIR] [--force]``.

Reads a segmented label image (2D integer ``.npy``, ``.tif``/``.tiff`` or ``.png``; 0 = background)
and writes DIR/cells.csv (area, centroid, M, c, theta, sigma_e, pressure and flags per cell),
DIR/shapes.png (c and the principal stress directions), DIR/shape_field.h5 (area-weighted box
averages of M: ``[initial] M = "file"`` of a scene reads it) and DIR/shapes.json. The stress
comes from the scene's energy and ``[model]`` (default: the ``[model]`` defaults). See
docs/experiments.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from epimech.commands import add_set_option, run_reporting


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "shapes",
        help="cell shapes and stresses of a segmented label image; an initial shape field",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("image", type=Path, help="label image: .npy, .tif/.tiff or .png of integer labels (0 = background)")
    p.add_argument("--pixel-size", type=float, default=1.0, help="pixel side in the scene's length unit (default 1)")
    p.add_argument("--scene", type=Path, default=None, help="scene whose energy and [model] give the stress")
    add_set_option(p)
    p.add_argument(
        "--box", type=float, default=None, help="side of the averaging boxes (default: 3 sqrt(median cell area))"
    )
    p.add_argument("--out", type=Path, default=None, help="output directory (default: results/<image>-shapes)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from epimech.experiments.segmentation import run_shapes
    from epimech.run.collective import on_root

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    out = args.out or Path("results") / f"{args.image.stem}-shapes"

    def measure() -> None:  # serial work: rank 0 measures and writes, the others wait for its verdict
        run_shapes(
            args.image,
            out,
            pixel_size=args.pixel_size,
            scene_path=args.scene,
            overrides=tuple(args.overrides),
            box=args.box,
            force=args.force,
        )

    def action() -> Path:
        on_root(comm, measure)
        return out

    return run_reporting(action, "cell shapes written to")
