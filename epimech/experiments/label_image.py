"""Segmented label images: one integer label per pixel, 0 the background, each cell its own label.

Read from a 2D integer ``.npy`` array, or a ``.tif``/``.tiff`` (tifffile) or ``.png`` (imageio)
label image, as Cellpose, Tissue Analyzer or EpiTools write them. Singleton axes (a 1-plane stack,
a one-channel image) are squeezed. What is not a label image is a named error: a float or boolean
image, negative labels, an empty image (no pixels, or no cell), a single label (one cell: a binary
mask, not a segmentation), an RGB picture; a file that cannot be read is an
:class:`UnreadableImageError`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from epimech.errors import EpimechError

#: File suffixes read, by reader.
SUFFIXES = {".npy": "numpy", ".tif": "tifffile", ".tiff": "tifffile", ".png": "imageio"}


class LabelImageError(EpimechError, ValueError):
    """A label image that cannot be used; the message names the file and the problem."""


class UnreadableImageError(LabelImageError):
    """The file does not exist, has an unknown suffix, or its reader fails on it."""


class NotALabelImageError(LabelImageError):
    """The array is not an integer label image with at least two cells (float, bool, empty, one label, RGB)."""


class PixelSizeError(LabelImageError):
    """The pixel size is not a finite number > 0."""


def _read_array(path: Path) -> np.ndarray:
    """The raw array of ``path`` by its suffix."""
    reader = SUFFIXES.get(path.suffix.lower())
    if reader is None:
        raise UnreadableImageError(
            f"label image '{path}': unknown suffix '{path.suffix}' (readable: {', '.join(sorted(SUFFIXES))})"
        )
    if not path.is_file():
        raise UnreadableImageError(f"label image '{path}' does not exist")
    try:
        if reader == "numpy":
            return np.asarray(np.load(path, allow_pickle=False))
        if reader == "tifffile":
            import tifffile

            return np.asarray(tifffile.imread(path))
        import imageio.v3 as iio

        return np.asarray(iio.imread(path, plugin="pillow"))
    except Exception as e:  # noqa: BLE001 - every reader failure (format, truncation, pickle) is one error
        raise UnreadableImageError(f"label image '{path}' cannot be read as {reader}: {e}") from None


def check_labels(a: np.ndarray, where: str = "label image") -> np.ndarray:
    """``a`` as a 2D int64 label array, or a :class:`NotALabelImageError` naming the problem."""
    a = np.asarray(a)
    if a.size == 0:
        raise NotALabelImageError(f"{where} is empty (shape {a.shape})")
    a = np.squeeze(a) if a.ndim > 2 else a
    if a.ndim != 2:
        what = "an RGB(A) or multi-channel picture" if a.ndim == 3 and a.shape[-1] in (3, 4) else "not 2D"
        raise NotALabelImageError(f"{where} has shape {a.shape}: {what}; a label image is one 2D integer array")
    if a.dtype == bool:
        raise NotALabelImageError(f"{where} is boolean (a mask); a label image numbers each cell 1, 2, ...")
    if not np.issubdtype(a.dtype, np.integer):
        raise NotALabelImageError(
            f"{where} has {a.dtype} pixels; a label image has integer labels (0 = background), "
            "not intensities: segment it first (e.g. Cellpose, Tissue Analyzer, EpiTools)"
        )
    labels = a.astype(np.int64)
    if labels.min() < 0:
        raise NotALabelImageError(f"{where} has negative labels (min {labels.min()}); labels are >= 0")
    cells = np.unique(labels[labels > 0])
    if len(cells) == 0:
        raise NotALabelImageError(f"{where} is empty: every pixel is background (label 0)")
    if len(cells) == 1:
        raise NotALabelImageError(
            f"{where} has a single label ({cells[0]}): a binary mask, not a segmentation into cells"
        )
    return labels


def read_label_image(path: str | Path) -> np.ndarray:
    """The checked (H, W) int64 labels of the file ``path`` (row 0 is the top of the image)."""
    p = Path(path)
    return check_labels(_read_array(p), f"label image '{p}'")


def check_pixel_size(s: float) -> float:
    """``s`` as a float, or a :class:`PixelSizeError`."""
    try:
        x = float(s)
    except (TypeError, ValueError):
        raise PixelSizeError(f"pixel size {s!r} is not a number") from None
    if not (np.isfinite(x) and x > 0.0):
        raise PixelSizeError(f"pixel size {s!r} must be a finite length > 0 (scene length units per pixel)")
    return x
