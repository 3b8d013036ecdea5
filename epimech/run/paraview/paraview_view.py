"""A ParaView view of an epimech run: c on the moving mesh with its colour bar, M as cell ellipses,
v as arrows, the time slider on the outputs.

    pvpython DIR/view.py                                  # a window
    pvbatch DIR/view.py --png view.png [--time T]         # off-screen (under ``xvfb-run`` without a display)
    ParaView: View > Python Shell > Run Script (DIR/view.py)

This file is copied into every run directory as ``view.py`` with ``RUN_DIR`` set to that directory
(:mod:`epimech.run.paraview.view_script`); it runs under ParaView's own Python (tested with Debian's
ParaView 5.11 and its XDMF3 reader), never inside epimech.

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

#: the linear map of the flat ring glyph (radius 0.5 in the source's x-z plane) onto the cell's
#: ellipse x^T M^-1 x = 1/4: its x and z axes to sqrt(M)'s columns, its (thin) y axis to z. VTK's
#: TensorGlyph reads the 9 components column by column, hence rows 1 and 2 swapped
RING_MAP = f"({SQRT_M})[:, [0, 2, 1], :] + numpy.array([[0, 0, 0], [0, 0, 1e-3], [0, 0, 0]])"


def run_directory() -> str:
    """This file's directory (run as a script), else RUN_DIR (e.g. pasted into a Python shell)."""
    here = globals().get("__file__")
    return os.path.dirname(os.path.abspath(here)) if here else RUN_DIR


def run_ranges(reader, times):
    """(c min, c max, max |v|, the tissue's (x0, x1, y0, y1)) over up to SAMPLED_TIMES outputs."""
    step = max(1, len(times) // SAMPLED_TIMES)
    cmin, cmax, vmax = math.inf, -math.inf, 0.0
    box = [math.inf, -math.inf, math.inf, -math.inf]
    for t in [*times[::step], times[-1]]:
        reader.UpdatePipeline(t)
        info = reader.GetPointDataInformation()
        lo, hi = info.GetArray("c").GetRange(0)
        cmin, cmax = min(cmin, lo), max(cmax, hi)
        vmax = max(vmax, info.GetArray("v").GetRange(-1)[1])
        b = reader.GetDataInformation().GetBounds()
        box = [min(box[0], b[0]), max(box[1], b[1]), min(box[2], b[2]), max(box[3], b[3])]
    return cmin, cmax, vmax, box


def glyph_lattice(pv, reader, t):
    """The regular lattice the glyphs sit on (points outside the tissue carry M = 0, v = 0), and its spacing."""
    reader.UpdatePipeline(t)
    x0, x1, y0, y1, _, _ = reader.GetDataInformation().GetBounds()
    side = max(x1 - x0, y1 - y0)
    spacing = side / LATTICE
    dims = [max(2, round((x1 - x0) / spacing) + 1), max(2, round((y1 - y0) / spacing) + 1), 1]
    return pv.ResampleToImage(Input=reader, SamplingDimensions=dims), spacing


def colour_by_c(pv, reader, view, cmin, cmax):
    """The tissue coloured by c, one colour range over the run, its colour bar on the right."""
    tissue = pv.Show(reader, view)
    pv.ColorBy(tissue, ("POINTS", "c"))
    lut = pv.GetColorTransferFunction("c")
    lut.ApplyPreset("Viridis (matplotlib)", True)
    lut.RescaleTransferFunction(cmin, cmax if cmax > cmin else cmin + 1e-12)
    lut.AutomaticRescaleRangeMode = "Never"
    tissue.SetScalarBarVisibility(view, True)
    bar = pv.GetScalarBar(lut, view)
    bar.Title, bar.ComponentTitle = "c", ""
    bar.WindowLocation, bar.Position, bar.ScalarBarLength = "Any Location", [0.89, 0.15], 0.7
    bar.TitleFontSize, bar.LabelFontSize = 18, 14
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    bar.AutomaticLabelFormat, bar.LabelFormat, bar.RangeLabelFormat = 0, "%.2g", "%.2g"


def add_ellipses(pv, reader, lattice, view, spacing):
    """M as white rings on the lattice: the cell ellipses, all at one scale."""
    axes = pv.PythonCalculator(Input=lattice, Expression=RING_MAP, ArrayName="ellipse_map")
    cell = math.sqrt(float(reader.GetPointDataInformation().GetArray("M").GetRange(0)[1]) or 1.0)
    ellipses = pv.TensorGlyph(Input=axes, GlyphType="Superquadric")  # a flat ring: the cell's outline
    ring = ellipses.GlyphType
    ring.Toroidal, ring.Thickness, ring.ThetaRoundness, ring.PhiRoundness = 1, 0.12, 1.0, 1.0
    ring.ThetaResolution, ring.PhiResolution = 48, 8
    ellipses.ExtractEigenvalues = 0  # the tensor maps the ring's axes (RING_MAP)
    ellipses.Tensors = ["POINTS", "ellipse_map"]
    ellipses.ScaleFactor = 0.8 * spacing / cell  # semi-axes 0.4 spacing at M = cell^2
    ellipses.ColorGlyphs = 0
    shown = pv.Show(ellipses, view)
    pv.ColorBy(shown, ("POINTS", ""))
    shown.AmbientColor = shown.DiffuseColor = [1.0, 1.0, 1.0]
    shown.Ambient, shown.Diffuse = 1.0, 0.0  # flat: no lighting


def add_arrows(pv, lattice, view, spacing, vmax):
    """v as red arrows on the lattice, the run's largest speed 1.5 spacings long."""
    arrows = pv.Glyph(Input=lattice, GlyphType="Arrow")
    arrows.OrientationArray, arrows.ScaleArray = ["POINTS", "v"], ["POINTS", "v"]
    arrows.ScaleFactor = 1.5 * spacing / vmax if vmax > 0 else 0.0
    arrows.GlyphMode = "All Points"
    drawn = pv.Show(arrows, view)
    pv.ColorBy(drawn, ("POINTS", ""))
    drawn.AmbientColor = drawn.DiffuseColor = [0.85, 0.1, 0.1]
    drawn.Ambient, drawn.Diffuse = 1.0, 0.0


def fit_camera(view, box, aspect):
    """Look down z at the box the tissue occupies over the run, leaving room for the colour bar."""
    x0, x1, y0, y1 = box
    w, h = x1 - x0, y1 - y0
    view.InteractionMode = "2D"
    view.CameraParallelProjection = 1
    view.CameraFocalPoint = [0.5 * (x0 + x1) + 0.07 * w, 0.5 * (y0 + y1), 0.0]
    view.CameraPosition = [0.5 * (x0 + x1) + 0.07 * w, 0.5 * (y0 + y1), 10.0 * max(w, h, 1e-12)]
    view.CameraViewUp = [0.0, 1.0, 0.0]
    view.CameraParallelScale = 0.55 * max(h, 1.2 * w / aspect)


def build_view(pv, fields_file, time=None, size=(1600, 900)):
    """The pipeline and the render view of ``size`` pixels at the output nearest ``time``; returns the view."""
    reader = pv.Xdmf3ReaderS(FileName=[fields_file])
    times = list(reader.TimestepValues) or [0.0]
    t = times[-1] if time is None else min(times, key=lambda s: abs(s - time))
    cmin, cmax, vmax, box = run_ranges(reader, times)
    view = pv.GetActiveViewOrCreate("RenderView")
    view.ViewSize = list(size)
    view.OrientationAxesVisibility = 0
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    view.Background = [1.0, 1.0, 1.0]
    colour_by_c(pv, reader, view, cmin, cmax)
    lattice, spacing = glyph_lattice(pv, reader, t)
    add_ellipses(pv, reader, lattice, view, spacing)
    add_arrows(pv, lattice, view, spacing, vmax)
    clock = pv.Show(pv.AnnotateTime(Format="t = {time:.4g}"), view)
    clock.WindowLocation, clock.FontSize, clock.Color = "Upper Left Corner", 18, [0.0, 0.0, 0.0]
    scene = pv.GetAnimationScene()
    scene.UpdateAnimationUsingDataTimeSteps()
    scene.AnimationTime = t
    fit_camera(view, box, size[0] / size[1])
    return view


def main(argv):
    parser = argparse.ArgumentParser(description="ParaView view of an epimech run (fields.xdmf)")
    parser.add_argument("--time", type=float, default=None, help="output time to show (default: the last)")
    parser.add_argument("--png", default=None, help="save a screenshot here and exit (pvbatch)")
    parser.add_argument("--size", default="1600x900", help="screenshot size WxH")
    args = parser.parse_args(argv)
    import paraview.simple as pv

    size = tuple(int(s) for s in args.size.split("x"))
    view = build_view(pv, os.path.join(run_directory(), "fields.xdmf"), args.time, size)
    if args.png:
        pv.SaveScreenshot(args.png, view, ImageResolution=list(size), TransparentBackground=0)
    else:
        pv.Render(view)
        if sys.argv and sys.argv[0].endswith(".py"):  # pvpython DIR/view.py: a window (not in the GUI's shell)
            pv.Interact(view)


if __name__ == "__main__":
    main(sys.argv[1:])
