"""Choice lists that scene keys are validated against, owned here and re-used by their modules.

The scene layer sits below the discretisation, so the names a scene may select (time schemes,
linear solvers, shape formulations, frames) live in this dolfinx-free module; the modules that
implement them import the same tuples (e.g. ``epimech.discretisation.forms.schemes.SCHEMES``).
"""

from __future__ import annotations

#: Implicit time schemes (epimech.discretisation.forms.schemes).
SCHEMES: tuple[str, ...] = ("midpoint", "bdf2", "backward_euler")

#: Linear solvers of each Newton iteration (epimech.discretisation.solvers.linear_solvers).
LINEAR_SOLVERS: tuple[str, ...] = ("auto", "mumps", "fieldsplit", "condensed_mumps", "condensed")

#: The linear solvers that eliminate a cell-wise M exactly (epimech.discretisation.solvers.condensation).
CONDENSED_SOLVERS: tuple[str, ...] = ("condensed_mumps", "condensed")

#: Element families of M: continuous Lagrange or cell-wise discontinuous (epimech.discretisation.forms.spaces).
M_FAMILIES: tuple[str, ...] = ("P", "DG")

#: Shape unknowns: M itself or its logarithm (epimech.discretisation.forms.formulations).
FORMULATIONS: tuple[str, ...] = ("direct", "log")

#: Frames of reference of the mesh (epimech.discretisation.forms.frames).
FRAMES: tuple[str, ...] = ("lagrangian", "eulerian")

#: Domain shapes (geometry.build_domain): the gmsh shapes, the structured rectangle and 'file'.
GEOMETRY_SHAPES: tuple[str, ...] = ("rectangle", "channel", "ellipse", "disk", "wing", "file")

#: Run kinds (epimech.run): 2D finite elements or the spatially uniform field.
SOLVER_KINDS: tuple[str, ...] = ("fem", "uniform")
