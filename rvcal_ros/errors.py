"""
The one error class for bad input.

Every problem with what a user hands rvcal (a file, a session, a request, a parameter)
raises a subclass of :class:`RvcalError` with a one-line message that names the
problem. The CLI turns it into ``error: ...`` and exit 2, the nodes into a refused
request. Anything else that escapes is a bug: the CLI prints the traceback and exits 1,
a node logs the traceback and keeps serving.
"""
from __future__ import annotations


class RvcalError(Exception):
    """Bad input; the message is one line for the user."""
