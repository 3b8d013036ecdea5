"""The linear and nonlinear solvers of one step: ``step_solver`` (SNES), ``linear_solvers`` (MUMPS, the
M-first preconditioner ``m_first``, the static condensation ``condensation``), ``jacobian_reuse``,
``predictor``, ``petsc_options``, ``solver_metrics``, ``failures`` (why a solve failed).
"""
