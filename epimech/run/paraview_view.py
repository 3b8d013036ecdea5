"""A ParaView view of an epimech run: c on the moving mesh with its colour bar, M as cell ellipses,
v as arrows, the time slider on the outputs.

    pvpython DIR/view.py                                  # a window
    pvbatch DIR/view.py --png view.png [--time T]         # off-screen (``xvfb-run -a`` without a display)
    ParaView: View > Python Shell > Run Script (DIR/view.py)

This file is copied into every run directory as ``view.py`` with ``RUN_DIR`` set to that directory
(:mod:`epimech.run.view_script`); it runs under ParaView's own Python (ParaView >= 5.10, its XDMF3
reader), never inside epimech.

The ellipse of a node is that of its cell-shape tensor M (semi-axes = square roots of M's
eigenvalues, the cell's shape) drawn at a common scale; arrows are v, with a common scale over the
run. Both are sampled on a regular lattice over the current tissue.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

RUN_DIR = "."  # the run directory (set when the run writes this file)
LATTICE = 24  # glyphs along the tissue's longer side
SAMPLED_TIMES = 12  # outputs read to fix the colour range and the arrow scale
#: sqrt(M) for 2x2 M padded to 3x3: (M + sqrt(det M) I2) / sqrt(tr M + 2 sqrt(det M)); 0 outside the tissue
SQRT_M = (
    "(M + (abs(numpy.linalg.det(M[:, :2, :2])) ** 0.5)[:, None, None] * numpy.diag([1.0, 1.0, 0.0]))"
    " / numpy.maximum((M[:, 0, 0] + M[:, 1, 1] + 2 * abs(numpy.linalg.det(M[:, :2, :2])) ** 0.5) ** 0.5,"
    " 1e-300)[:, None, None]"
)


def run_directory() -> str:
    """This file's directory (run as a script), else RUN_DIR (e.g. pasted into a Python shell)."""
    here = globals().get("__file__")
    return os.path.dirname(os.path.abspath(here)) if here else RUN_DIR


def run_ranges(reader, times):
    """(c min, c max, max |v|) over up to SAMPLED_TIMES outputs."""
    step = max(1, len(times) // SAMPLED_TIMES)
    cmin, cmax, vmax = math.inf, -math.inf, 0.0
    for t in [*times[::step], times[-1]]:
        reader.UpdatePipeline(t)
        info = reader.GetPointDataInformation()
        lo, hi = info.GetArray("c").GetRange(0)
        cmin, cmax = min(cmin, lo), max(cmax, hi)
        vmax = max(vmax, info.GetArray("v").GetRange(-1)[1])
    return cmin, cmax, vmax


def glyph_lattice(pv, reader, t):
    """The regular lattice the glyphs sit on (points outside the tissue carry M = 0, v = 0), and its spacing."""
    reader.UpdatePipeline(t)
    x0, x1, y0, y1, _, _ = reader.GetDataInformation().GetBounds()
    side = max(x1 - x0, y1 - y0)
    spacing = side / LATTICE
    dims = [max(2, round((x1 - x0) / spacing) + 1), max(2, round((y1 - y0) / spacing) + 1), 1]
    return pv.ResampleToImage(Input=reader, SamplingDimensions=dims), spacing


def build_view(pv, fields_file, time=None):
    """The pipeline and the render view; returns (view, times)."""
    reader = pv.Xdmf3ReaderS(FileName=[fields_file])
    times = list(reader.TimestepValues) or [0.0]
    t = times[-1] if time is None else min(times, key=lambda s: abs(s - time))
    cmin, cmax, vmax = run_ranges(reader, times)
    view = pv.GetActiveViewOrCreate("RenderView")
    view.OrientationAxesVisibility = 0
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    view.Background = [1.0, 1.0, 1.0]
    tissue = pv.Show(reader, view)
    pv.ColorBy(tissue, ("POINTS", "c"))
    lut = pv.GetColorTransferFunction("c")
    lut.ApplyPreset("Viridis (matplotlib)", True)
    lut.RescaleTransferFunction(cmin, cmax if cmax > cmin else cmin + 1e-12)
    lut.AutomaticRescaleRangeMode = "Never"
    tissue.SetScalarBarVisibility(view, True)
    bar = pv.GetScalarBar(lut, view)
    bar.Title, bar.ComponentTitle = "c (cell elongation)", ""
    bar.Orientation, bar.WindowLocation = "Horizontal", "Lower Center"
    bar.TitleFontSize, bar.LabelFontSize = 16, 14
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    lattice, spacing = glyph_lattice(pv, reader, t)
    axes = pv.PythonCalculator(Input=lattice, Expression=SQRT_M, ArrayName="semi_axes")
    cell = math.sqrt(float(reader.GetPointDataInformation().GetArray("M").GetRange(0)[1]) or 1.0)
    ellipses = pv.TensorGlyph(Input=axes, GlyphType="Sphere")
    ellipses.Tensors = ["POINTS", "semi_axes"]
    ellipses.ScaleFactor = 0.8 * spacing / cell  # a sphere of radius 0.5: semi-axes 0.4 spacing at M = cell^2
    ellipses.ColorGlyphs = 0
    shown = pv.Show(ellipses, view)
    pv.ColorBy(shown, ("POINTS", ""))
    shown.AmbientColor = shown.DiffuseColor = [0.95, 0.95, 0.95]
    shown.Ambient, shown.Diffuse = 1.0, 0.0  # flat ellipses: no lighting
    arrows = pv.Glyph(Input=lattice, GlyphType="Arrow")
    arrows.OrientationArray, arrows.ScaleArray = ["POINTS", "v"], ["POINTS", "v"]
    arrows.ScaleFactor = 1.5 * spacing / vmax if vmax > 0 else 0.0
    arrows.GlyphMode = "All Points"
    drawn = pv.Show(arrows, view)
    pv.ColorBy(drawn, ("POINTS", ""))
    drawn.AmbientColor = drawn.DiffuseColor = [0.85, 0.1, 0.1]
    drawn.Ambient, drawn.Diffuse = 1.0, 0.0
    scene = pv.GetAnimationScene()
    scene.UpdateAnimationUsingDataTimeSteps()
    scene.AnimationTime = t
    view.InteractionMode = "2D"
    pv.ResetCamera(view)
    return view, times


def main(argv):
    parser = argparse.ArgumentParser(description="ParaView view of an epimech run (fields.xdmf)")
    parser.add_argument("--time", type=float, default=None, help="output time to show (default: the last)")
    parser.add_argument("--png", default=None, help="save a screenshot here and exit (pvbatch)")
    parser.add_argument("--size", default="1600x900", help="screenshot size WxH")
    args = parser.parse_args(argv)
    import paraview.simple as pv

    view, _ = build_view(pv, os.path.join(run_directory(), "fields.xdmf"), args.time)
    if args.png:
        w, h = (int(s) for s in args.size.split("x"))
        pv.SaveScreenshot(args.png, view, ImageResolution=[w, h], TransparentBackground=0)
    else:
        pv.Render(view)
        if sys.argv and sys.argv[0].endswith(".py"):  # pvpython DIR/view.py: a window (not in the GUI's shell)
            pv.Interact(view)


if __name__ == "__main__":
    main(sys.argv[1:])
