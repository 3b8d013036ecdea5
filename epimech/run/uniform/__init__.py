"""The uniform-field run, written once: ``problem`` (the compiled uniform step), ``batch`` (n points
stepped together: the one uniform stepper), ``rows`` (their series rows), ``run`` (a single run: a
batch of one with the outputs of every run), ``memory`` (uniform runs in memory, for sweeps and
fits).
"""
