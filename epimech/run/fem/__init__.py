"""The 2D finite-element run (``simulation``)."""
