"""Run by ParaView's ``pvpython`` (tests/test_paraview.py): open a fields.xdmf with ParaView's XDMF3
reader and print, as JSON, what a user would see at each output time: the dataset type, its arrays
and their components, the bounds, the area mean of c (IntegrateVariables), mean M, and the largest
value of a Calculator ``mag(v)*c``. ParaView's Python only: no epimech, no numpy from our venv."""

import json
import sys

import paraview.simple as pv
from paraview import servermanager as sm


def arrays(data):
    return {data.GetArrayName(i): data.GetArray(i).GetNumberOfComponents() for i in range(data.GetNumberOfArrays())}


def probe(path):
    reader = pv.Xdmf3ReaderS(FileName=[path])
    integral = pv.IntegrateVariables(Input=reader)
    calc = pv.Calculator(Input=reader, Function="mag(v)*c", ResultArrayName="speed_times_c")
    out = []
    for t in reader.TimestepValues:
        reader.UpdatePipeline(t)
        grid = sm.Fetch(reader)
        integral.UpdatePipeline(t)
        sums = sm.Fetch(integral)
        calc.UpdatePipeline(t)
        M = grid.GetPointData().GetArray("M")
        area = sums.GetCellData().GetArray("Area").GetValue(0)
        n = grid.GetNumberOfPoints()
        out.append(
            {
                "t": t,
                "type": grid.GetClassName(),
                "points": n,
                "cells": grid.GetNumberOfCells(),
                "point_arrays": arrays(grid.GetPointData()),
                "cell_arrays": arrays(grid.GetCellData()),
                "bounds": list(grid.GetBounds()),
                "c_mean": sums.GetPointData().GetArray("c").GetValue(0) / area,
                "M_mean": [sum(M.GetComponent(i, k) for i in range(n)) / n for k in range(9)],
                "speed_times_c_max": calc.GetPointDataInformation().GetArray("speed_times_c").GetRange(0)[1],
            }
        )
    return out


if __name__ == "__main__":
    print(json.dumps(probe(sys.argv[1])))
