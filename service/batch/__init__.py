"""Offline (batch) trajectory correction, simulated drives and end-to-end scoring.

``lanenav correct`` reads a recorded drive (GNSS track plus camera frames), runs the
service's own model + map composition (:class:`service.localize.Localizer`) on every
frame, and decodes the whole drive at once with the lane model the service steps through
online (:mod:`mapmatch.lanemodel`: forward-backward over lane x GNSS offset). ``lanenav simulate-drive`` renders a drive with known
true lanes on an HD map; ``lanenav score`` compares the two.
"""

from service.batch.errors import BatchError, FrameError, TrackError

__all__ = ["BatchError", "FrameError", "TrackError"]
