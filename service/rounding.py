"""Rounding of numbers in JSON answers to what they can mean.

A float printed with 16-17 significant digits claims a precision nothing here has: a
GNSS fix is good to metres, the snapped position to centimetres, a probability from the
network to a few per mille. The HTTP service and the command line round with these
helpers just before serialising, so that the numbers stay floats (the OpenAPI types do not
change) and every output rounds the same quantity the same way.

=============================  =========  ==================================
quantity                        decimals   resolution
=============================  =========  ==================================
latitude / longitude, degrees   7          1e-7 deg = 1.1 cm of latitude
heading, degrees                2          0.01 deg
metres                          3          1 mm
probability, uncertainty        4          1e-4
image pixels                    2          0.01 px
unit-vector components          6          1e-6
=============================  =========  ==================================

Rounding is half-to-even (Python's :func:`round`); ``None``, NaN and infinities pass
through unchanged. A probability vector is rounded as a whole so that it keeps its sum
(:func:`probabilities`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

COORDINATE_DECIMALS = 7
HEADING_DECIMALS = 2
METRE_DECIMALS = 3
PROBABILITY_DECIMALS = 4
PIXEL_DECIMALS = 2
UNIT_DECIMALS = 6


def _round(value: float | None, decimals: int) -> float | None:
    if value is None:
        return None
    v = float(value)
    if not math.isfinite(v):
        return v
    return round(v, decimals) + 0.0  # + 0.0: no "-0.0" in the output


def coordinate_deg(value: float | None) -> float | None:
    """A latitude or longitude, degrees, to 1e-7 deg (about 1 cm)."""
    return _round(value, COORDINATE_DECIMALS)


def heading_deg(value: float | None) -> float | None:
    """A heading or any angle, degrees, to 0.01 deg."""
    return _round(value, HEADING_DECIMALS)


def metres(value: float | None) -> float | None:
    """A distance or offset, metres, to 1 mm."""
    return _round(value, METRE_DECIMALS)


def probability(value: float | None) -> float | None:
    """A probability or an uncertainty in [0, 1], to 4 decimals."""
    return _round(value, PROBABILITY_DECIMALS)


def probabilities(values: Iterable[float]) -> list[float]:
    """A probability vector, each entry to 4 decimals, keeping its sum.

    Largest-remainder rounding: entries are floored to 1e-4 and the units left over go to
    the largest remainders, so a distribution that sums to 1 still sums to 1 (to float
    precision) instead of drifting by up to ``n * 5e-5``."""
    vals = [float(v) for v in values]
    if not vals or not all(math.isfinite(v) for v in vals):
        return [_round(v, PROBABILITY_DECIMALS) for v in vals]
    scale = 10**PROBABILITY_DECIMALS
    units = [v * scale for v in vals]
    floors = [math.floor(u) for u in units]
    left = round(sum(units)) - sum(floors)
    by_remainder = sorted(range(len(vals)), key=lambda i: floors[i] - units[i])
    for i in by_remainder[: max(0, left)]:
        floors[i] += 1
    return [f / scale + 0.0 for f in floors]


def pixels(values: Iterable[float]) -> list[float]:
    """Image coordinates, pixels, to 0.01 px."""
    return [_round(v, PIXEL_DECIMALS) for v in values]


def image_line(abc: Iterable[float]) -> list[float]:
    """A line ``a x + b y + c = 0`` in pixels with ``(a, b)`` a unit vector: ``a``, ``b``
    to 1e-6, ``c`` to 0.01 px (the line then moves by well under 0.01 px in a 4k frame)."""
    a, b, c = abc
    return [_round(a, UNIT_DECIMALS), _round(b, UNIT_DECIMALS), _round(c, PIXEL_DECIMALS)]
