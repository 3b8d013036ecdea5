"""Run by ParaView's ``pvpython`` (tests/test_paraview.py): the cell-ellipse glyph of a run's view.py.
Its RING_MAP (evaluated as ParaView's Python Calculator does, on M as (n, 3, 3)) fed to VTK's
TensorGlyph (columns read as ParaView's view.py sets it up) must trace x^T M^-1 x = const around each
M. Prints the relative spread of x^T M^-1 x over each ring, as JSON."""

import importlib.util
import json
import sys

import numpy
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkPoints
from vtkmodules.vtkCommonDataModel import vtkPolyData
from vtkmodules.vtkFiltersCore import vtkTensorGlyph
from vtkmodules.vtkFiltersSources import vtkSuperquadricSource


def spread(ring_map, M):
    A = eval(ring_map, {"numpy": numpy, "M": M[None]})[0]
    points = vtkPoints()
    points.InsertNextPoint(0.0, 0.0, 0.0)
    data = vtkPolyData()
    data.SetPoints(points)
    tensors = vtkDoubleArray()
    tensors.SetNumberOfComponents(9)
    tensors.InsertNextTuple(list(A.reshape(-1)))
    data.GetPointData().SetTensors(tensors)
    ring = vtkSuperquadricSource()
    ring.SetToroidal(1)
    ring.SetThickness(1e-3)
    ring.SetThetaResolution(64)
    glyph = vtkTensorGlyph()
    glyph.SetInputData(data)
    glyph.SetSourceConnection(ring.GetOutputPort())
    glyph.ExtractEigenvaluesOff()
    glyph.Update()
    x = vtk_to_numpy(glyph.GetOutput().GetPoints().GetData())
    q = numpy.einsum("ni,ij,nj->n", x[:, :2], numpy.linalg.inv(M[:2, :2]), x[:, :2])
    return float((q.max() - q.min()) / q.mean()), float(numpy.abs(x[:, 2]).max())


if __name__ == "__main__":
    spec = importlib.util.spec_from_file_location("view", sys.argv[1])
    view = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(view)
    shapes = []
    for a, b, angle in [(1.0, 1.0, 0.0), (2.0, 0.5, 0.0), (1.5, 0.4, 0.7), (0.3, 0.9, -1.2)]:
        R = numpy.array([[numpy.cos(angle), -numpy.sin(angle), 0], [numpy.sin(angle), numpy.cos(angle), 0], [0, 0, 1]])
        shapes.append(R @ numpy.diag([a, b, 0.0]) @ R.T)
    print(json.dumps([spread(view.RING_MAP, M) for M in shapes]))
