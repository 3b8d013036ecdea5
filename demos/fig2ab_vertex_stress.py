"""Paper Fig. 2a,b: coarse-grained (symbols) against vertex-model (lines) stress, kappa0/(K A0) = 0.04.

(a) sigma_xx^ex = 0 (isotropic), (b) sigma_xx^ex = 0.04; sigma_xy^ex = sigma_yy^ex = 0.

    python demos/fig2ab_vertex_stress.py [--quick] [--out DIR] [--cells N] [--tiling voronoi|hexagonal]

Writes fig2ab_vertex_stress.png, .json and .csv (default results/figures; the gallery: --out docs/figures).
"""

from __future__ import annotations

import sys
from pathlib import Path

from epimech.vertex.validation import run_demo


def main(argv: list[str] | None = None, out: Path | None = None, quick: bool = False) -> list[Path]:
    """Run the demo; returns the files written. ``quick`` (or ``--quick``): well under a minute."""
    return run_demo(
        "fig2ab_vertex_stress",
        kappas=(0.04,),
        sigmas=(0.0, 0.04),
        title="Fig. 2a,b: vertex model vs coarse-grained stress",
        argv=argv,
        out=out,
        quick=quick,
    )


if __name__ == "__main__":
    main(sys.argv[1:])
