"""Discretisation layer: spaces, frames, time schemes, the step residual and its solver."""
