"""Paper Fig. S2: coarse-grained (symbols) against vertex-model (lines) stress.

Rows kappa0/(K A0) = 0.02, 0.04; columns sigma_xx^ex = 0, 0.02, 0.04 (sigma_xy^ex = sigma_yy^ex = 0).

    python demos/figS2_vertex_stress.py [--quick] [--out DIR] [--cells N] [--tiling voronoi|hexagonal]

Writes figS2_vertex_stress.png, .json and .csv (default results/figures; the gallery: --out docs/figures).
"""

from __future__ import annotations

import sys
from pathlib import Path

from epimech.vertex.validation import KAPPAS, SIGMAS, run_demo


def main(argv: list[str] | None = None, out: Path | None = None, quick: bool = False) -> list[Path]:
    """Run the demo; returns the files written. ``quick`` (or ``--quick``): well under a minute."""
    return run_demo(
        "figS2_vertex_stress",
        kappas=KAPPAS,
        sigmas=SIGMAS,
        title="Fig. S2: vertex model vs coarse-grained stress",
        argv=argv,
        out=out,
        quick=quick,
    )


if __name__ == "__main__":
    main(sys.argv[1:])
