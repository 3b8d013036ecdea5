"""The figure gallery: which demo reproduces which paper figure, and the runner."""
