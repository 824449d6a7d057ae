"""mapmatch: vector HD maps, carriageway matching, lateral snapping, lane-change guidance.

Pure geometry on numpy, shapely and pyproj; never imports ``model`` or ``service``.
"""

from mapmatch.errors import MapLoadError, MapMatchError
from mapmatch.formats import SUPPORTED_FORMATS
from mapmatch.hdmap import HDMap, load_map
from mapmatch.loading import parse_origin
from mapmatch.types import GnssFix, Guidance, LaneGeometry, LaneInfo, RoadMatch, SnappedPosition

__all__ = [
    "GnssFix",
    "Guidance",
    "HDMap",
    "LaneGeometry",
    "LaneInfo",
    "MapLoadError",
    "MapMatchError",
    "RoadMatch",
    "SUPPORTED_FORMATS",
    "SnappedPosition",
    "load_map",
    "parse_origin",
]
