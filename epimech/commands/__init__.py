"""Command-line commands (one module each, see :mod:`epimech.cli`)."""
