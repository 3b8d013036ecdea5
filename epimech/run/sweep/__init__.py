"""Parameter sweeps: ``sweep`` (the run of a sweep file, which :mod:`epimech.scene.sweep_file` parses),
``work`` (tasks and their distribution over ranks), ``table`` (the growing table).
"""
