"""Vertex-model validation of the coarse-grained stress (tilings, relaxation, coarse-graining)."""
