"""Errors of the data engine.

:class:`DatagenError`: a drive or a frame set that cannot be made as asked (unknown mount
or look, a map too small to plan a drive on, an unwritable output); the command line
prints its message as one line and exits 2.
"""

from __future__ import annotations


class DatagenError(Exception):
    """Base of data-engine errors the user can fix (bad option, unusable map, bad folder)."""
