"""The one error a ``lanenav`` command raises for a mistake in what it was given.

A command raises :class:`CommandError` with its one-line message (a bad option, a file
it cannot read, a map that does not load); ``service.cli.main`` prints it as
``lanenav <command>: <message>`` on stderr and exits 2, so no command formats its own
failure or picks the exit status.
"""

from __future__ import annotations


class CommandError(Exception):
    """A command's input was wrong; ``str(e)`` is the one line the user sees."""
