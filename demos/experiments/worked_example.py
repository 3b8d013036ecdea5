"""The worked example of docs/experiments.md, end to end (serial, ~1-2 min on a laptop).

    .venv/bin/python demos/experiments/worked_example.py [--out results/experiments] [--figures DIR]

1. make_data.py: OUT/cells.tif (label image) and OUT/relaxation.csv (c(t) in seconds);
2. ``epimech shapes OUT/cells.tif --pixel-size 0.05 --out OUT/shapes``: cells.csv, shapes.png,
   shape_field.h5;
3. ``epimech run relax_from_image.toml`` from that shape field: OUT/run;
4. ``epimech fit fit_relaxation.toml``: tau_r = eta1 from the curve (OUT/fit);
5. ``epimech fit fit_pair.toml``: gamma0 and eta1 together, reported not identifiable (OUT/fit_pair).

``--figures DIR`` copies shapes.png, fit.png and the pair's profiles.png to DIR as
experiments_shapes.png, experiments_fit.png, experiments_profiles.png (docs/figures for the docs).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from epimech.cli import main as epimech

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import make_data  # noqa: E402  (the data script next to this one)


def fit_file(template: str, out: Path) -> Path:
    """The fit file ``template`` with its scene and data paths made absolute (any --out works)."""
    text = (HERE / template).read_text()
    text = text.replace('"stretch_seconds.toml"', json.dumps(str(HERE / "stretch_seconds.toml")))
    text = text.replace('"../../results/experiments/relaxation.csv"', json.dumps(str(out / "relaxation.csv")))
    path = out / template
    path.write_text(text)
    return path


def run(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    sys.argv = ["make_data.py", "--out", str(out)]
    make_data.main()
    steps = [
        ["shapes", str(out / "cells.tif"), "--pixel-size", "0.05", "--out", str(out / "shapes"), "--force"],
        [
            "run",
            str(HERE / "relax_from_image.toml"),
            "--set",
            f"initial.file={json.dumps(str(out / 'shapes' / 'shape_field.h5'))}",
            "--out",
            str(out / "run"),
            "--force",
            "--no-progress",
        ],
        ["fit", str(fit_file("fit_relaxation.toml", out)), "--out", str(out / "fit"), "--force"],
        ["fit", str(fit_file("fit_pair.toml", out)), "--out", str(out / "fit_pair"), "--force"],
    ]
    for argv in steps:
        if epimech(argv) != 0:
            raise SystemExit(f"epimech {' '.join(argv)} failed")
    fit = json.loads((out / "fit" / "fit.json").read_text())
    pair = json.loads((out / "fit_pair" / "fit.json").read_text())
    summary = {
        "tau_r": fit["parameters"]["model.eta1"],  # tau_r = eta1 / (2 Gamma(0)), Gamma(0) = 0.5
        "tau_r_standard_error": fit["standard_errors"]["model.eta1"],
        "tau_r_interval_95": fit["profiles"]["model.eta1"]["interval"],
        "fit_wall_time": fit["fit_wall_time"],
        "fit_runs": fit["fit_evaluations"],
        "pair_identifiable": pair["identifiable"],
        "pair_correlation": pair["correlation"][0][1],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/experiments"))
    ap.add_argument("--figures", type=Path, default=None, help="copy the figures into this directory")
    args = ap.parse_args()
    out = args.out.resolve()
    summary = run(out)
    print(json.dumps(summary, indent=2))
    if args.figures is not None:
        args.figures.mkdir(parents=True, exist_ok=True)
        for src, name in (
            ("shapes/shapes.png", "shapes"),
            ("fit/fit.png", "fit"),
            ("fit_pair/profiles.png", "profiles"),
        ):
            shutil.copy(out / src, args.figures / f"experiments_{name}.png")


if __name__ == "__main__":
    main()
