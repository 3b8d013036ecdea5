"""The time loop of every run and its step control: ``loop`` (SceneRun: outputs, checkpoints, restart),
``stepper`` (one attempt of n points: the one step logic), ``control`` (fixed steps), ``adaptive``
(error-controlled steps).
"""
