"""The run of every solver and its step control.

``solver`` (what a solver gives the run: the protocols), ``base`` (the solvers' shared defaults and
``run()``), ``loop`` (``run_solver``: the directory, run.json, outputs, checkpoints, restart, and the
time loop of a step-by-step solver), ``stepper`` (one attempt of n points: the one step logic of
every run), ``control`` (fixed steps of n points), ``adaptive`` (error-controlled steps).
"""
