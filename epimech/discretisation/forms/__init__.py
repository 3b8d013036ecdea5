"""The weak form of one time step: ``spaces``, ``frames`` (Lagrangian / Eulerian), ``schemes`` (time
schemes as objects), ``formulations`` (M or log M), ``shape_equation`` (Eq. 2), ``residual``,
``sources``.
"""
