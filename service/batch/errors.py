"""Errors of batch correction.

:class:`BatchError` is the base; the command line prints its message as one line and
exits non-zero. It is not a :class:`service.errors.ServiceError` because that module
belongs to the HTTP edge (it imports FastAPI), which the batch tools do not need.
"""

from __future__ import annotations


class BatchError(Exception):
    """Base of batch-correction errors the user can fix (bad file, bad option)."""


class TrackError(BatchError):
    """A track file that cannot be used at all (unreadable, missing columns, no fix)."""


class FrameError(BatchError):
    """Frames that cannot be used at all (folder or video missing or unreadable)."""
