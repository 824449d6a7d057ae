"""Every map format read into one ``RawMap``: ``read_raw_map(path, origin_latlon=None)``.

The format is told by the extension and, where that is ambiguous (``.osm``, no extension),
by the content: the XML root (``<osm>``, ``<osm_xy>``, ``<OpenDRIVE>``), whether an ``<osm>``
document holds Lanelet2 ``lanelet`` relations (else its ``highway=*`` ways are read as
OpenStreetMap lanes), the PBF magic, or a JSON object. Every refusal lists
``SUPPORTED_FORMATS`` so a user sees at once what would work. ``docs/MAPS.md`` describes each
format and its limits.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

from mapmatch.errors import MapLoadError
from mapmatch.formats import SUPPORTED_FORMATS, supported_formats_text
from mapmatch.geojson_lanes import load_geojson_lanes
from mapmatch.lanelet2_osm import load_lanelet2_osm
from mapmatch.opendrive import opendrive_from_root
from mapmatch.osm_lanes import load_osm_lanes
from mapmatch.raw import RawMap


def _unsupported(why: str, path: str) -> MapLoadError:
    return MapLoadError(f"{why}; {supported_formats_text()}", path)


def _has_lanelets(root: ET.Element) -> bool:
    for rel in root.iter("relation"):
        for t in rel.findall("tag"):
            if t.get("k") == "type" and t.get("v") == "lanelet":
                return True
    return False


def _read_xml(path: str, origin_latlon, strict: bool) -> RawMap:
    kind = {".xodr": "OpenDRIVE", ".osm": "OSM", ".osm_xy": "OSM"}.get(
        os.path.splitext(path.lower())[1], "XML map"
    )
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        what = f"an {kind} XML file" if kind != "XML map" else "a readable XML map"
        raise _unsupported(f"not {what} ({e})", path) from e
    except OSError as e:
        raise MapLoadError(f"cannot read file ({e.strerror})", path) from e
    if root.tag == "OpenDRIVE":
        return _as(opendrive_from_root(root, path, origin_latlon, strict), 2)
    if root.tag == "osm_xy":
        return _as(load_lanelet2_osm(path, origin_latlon, strict, root=root), 1)
    if root.tag == "osm":
        if _has_lanelets(root):
            return _as(load_lanelet2_osm(path, origin_latlon, strict, root=root), 0)
        # No lanelets: plain OpenStreetMap, read with osmium like a .osm.pbf.
        return _as(load_osm_lanes(path, strict=strict), 3)
    raise _unsupported(f"XML root element <{root.tag}> is not a map", path)


def _as(raw: RawMap, kind: int) -> RawMap:
    """``raw`` labelled with the format (``SUPPORTED_FORMATS[kind]``) it was read as."""
    raw.format = SUPPORTED_FORMATS[kind][0]
    return raw


#: Loader refusals that mean "this file is not that format" (as opposed to a broken map of
#: the right format): they get the list of supported formats appended.
_NOT_THIS_FORMAT = (
    "not a JSON file",
    "not a GeoJSON FeatureCollection",
    "no features",
    "no lanelet relations",
    "no nodes",
    "not an OSM",
    "not an OpenDRIVE",
    "not a readable OpenStreetMap file",
)


def read_raw_map(
    path: str | os.PathLike, origin_latlon: tuple[float, float] | None = None, strict: bool = False
) -> RawMap:
    """The loaders' common ``RawMap`` of any supported file (see the module docstring)."""
    try:
        return _read_raw_map(path, origin_latlon, strict)
    except MapLoadError as e:
        if len(e.problems) == 1 and e.problems[0].startswith(_NOT_THIS_FORMAT):
            if "supported map formats" not in e.problems[0]:
                raise _unsupported(e.problems[0], e.path or os.fspath(path)) from e
        raise


def _read_raw_map(path, origin_latlon, strict: bool) -> RawMap:
    p = os.fspath(path)
    if not os.path.exists(p):
        raise MapLoadError("no such file", p)
    if os.path.isdir(p):
        raise MapLoadError("is a directory, not a map file", p)
    try:
        with open(p, "rb") as f:
            head = f.read(512)
    except OSError as e:
        raise MapLoadError(f"cannot read file ({e.strerror})", p) from e
    if not head.strip():
        raise _unsupported("empty file", p)
    low = p.lower()
    if low.endswith(".pbf") or b"OSMHeader" in head[:32]:
        return _as(load_osm_lanes(p, strict=strict), 3)
    ext = os.path.splitext(low)[1]
    if ext in (".geojson", ".json") or head.lstrip().startswith(b"{"):
        return _as(load_geojson_lanes(p, strict=strict), 4)
    if ext in (".osm", ".osm_xy", ".xodr", ".xml") or head.lstrip().startswith(b"<"):
        return _read_xml(p, origin_latlon, strict)
    raise _unsupported("unknown map format", p)


def parse_origin(text: str) -> tuple[float, float]:
    """``"LAT,LON"`` (degrees) -> ``(lat, lon)``; ``ValueError`` naming what is wrong."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise ValueError(f"map origin must be LAT,LON in degrees, got {text!r}")
    try:
        lat, lon = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"map origin must be LAT,LON in degrees, got {text!r}") from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ValueError(f"map origin {text!r} is out of range (lat -90..90, lon -180..180)")
    return lat, lon
