"""Analysis: stability of the energy, closed-form solutions, manufactured solutions."""
