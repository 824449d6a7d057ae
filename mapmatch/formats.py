"""The map formats ``mapmatch`` reads, named in every refusal of a map file.

A leaf module: the format readers and the dispatch in :mod:`mapmatch.loading` import it,
it imports nothing of ``mapmatch``.
"""

from __future__ import annotations

#: (name, file names) of every format ``load_map`` reads; used in every refusal.
SUPPORTED_FORMATS: tuple[tuple[str, str], ...] = (
    ("Lanelet2 OSM", ".osm"),
    ("INTERACTION Lanelet2 in metres", ".osm_xy"),
    ("ASAM OpenDRIVE 1.4-1.8", ".xodr"),
    ("OpenStreetMap roads with lane tags", ".osm, .osm.pbf"),
    ("GeoJSON lanes (docs/GEOJSON_LANES.md)", ".geojson, .json"),
)


def supported_formats_text() -> str:
    return "supported map formats: " + "; ".join(f"{n} ({e})" for n, e in SUPPORTED_FORMATS)
