"""Parameter sweeps: ``sweep`` (sweep files and the run), ``work`` (tasks and their distribution over
ranks), ``table`` (the growing table).
"""
