"""The base of every error that is the user's input or a named run failure.

The command line prints these as one message (no traceback) and exits with status 2.
"""


class EpimechError(Exception):
    """An error whose message names the problem (a key, a value, a boundary, a time and place)."""
