"""What a run writes and reads back: ``writers`` (run.json, series.h5, fields.xdmf), ``checkpoint``,
``faults`` (a write that fails during a run), ``lock`` (one live run per directory),
``field_frames`` (fields.xdmf read back).
"""
