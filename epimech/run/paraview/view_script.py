"""``DIR/view.py``, written with every 2D run: the ParaView script :mod:`epimech.run.paraview.paraview_view`
(its source; it runs under ParaView's Python, never imported here) with ``RUN_DIR`` set to the run
directory and the region names of the ``region`` array in its docstring."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from epimech import _dolfinx  # noqa: F401

from mpi4py import MPI

SOURCE = Path(__file__).with_name("paraview_view.py")


def region_names(regions: Mapping[str, int]) -> str:
    """``"1 = hinge, 2 = blade"``: the values of the cell array ``region`` and their names."""
    return ", ".join(f"{tag} = {name}" for name, tag in sorted(regions.items(), key=lambda r: r[1]))


def view_script(out: Path, regions: Mapping[str, int]) -> str:
    """The text of ``out/view.py``."""
    text = SOURCE.read_text()
    marker = 'RUN_DIR = "."'
    assert marker in text, f"{SOURCE} sets RUN_DIR"
    text = text.replace(marker, f"RUN_DIR = {str(out.resolve())!r}", 1)
    if names := region_names(regions):
        text = text.replace('"""\n\nfrom __future__', f'Cell array ``region``: {names}.\n"""\n\nfrom __future__', 1)
    return text


def write_view_script(path: Path, regions: Mapping[str, int], comm: MPI.Comm) -> None:
    """Write the script on rank 0 (atomically)."""
    if comm.rank == 0:
        tmp = path.with_suffix(".py.tmp")
        tmp.write_text(view_script(path.parent, regions))
        tmp.replace(path)
