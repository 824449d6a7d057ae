"""No cyclic garbage collection while a batch builds its many small objects.

A batch match, snap or lane-model decode of a long track makes hundreds of thousands of
tuples, dataclasses and arrays and no reference cycles, while the caller holds as many
(the track's fixes, the matches). Every collection the allocations trigger walks all of
them again: a third to a half of a 20 000-fix batch (``lanenav bench map``), a third of
a 200 000-row track read (``service.batch.tracks.read_track``). Pausing the collector
for the batch frees nothing later than reference counting does anyway.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def no_cyclic_gc() -> Iterator[None]:
    """Disable the cyclic collector inside the block; it resumes after, as it was."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
