"""The one exception type that reaches users.

Every layer raises :class:`TeelabError` for bad input. The command line prints it as a
single ``teelab: error: ...`` line and exits 2; anything else is a bug and keeps its
traceback.
"""


class TeelabError(Exception):
    """Bad input or a refused request, explained in one line."""
