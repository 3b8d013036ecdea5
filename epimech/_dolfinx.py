"""Import DOLFINx's binary-wheel bootstrap before any other FEniCSx/PETSc module.

``dolfinx_solver`` must be imported before ``dolfinx``, ``petsc4py`` or ``mpi4py`` bindings are
loaded (it orders MPI ahead of the compiled modules). Every epimech module that needs DOLFINx
imports this one first.
"""

import dolfinx_solver  # bootstrap: before dolfinx, petsc4py, mpi4py
