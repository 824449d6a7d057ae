"""The local metric frame of a map: transverse Mercator at the map's origin (pyproj).

WGS84 appears only at the edges; everything inside ``mapmatch`` measures in these metres
(x east, y north). Never measure in degrees or in Web Mercator (30 % too long at 40 deg).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyproj import Transformer

#: Maps whose every node lies within this many degrees of (0, 0) use "pseudo" lat/lon: the
#: INTERACTION / levelX convention of metres projected with UTM zone 31 from origin (0, 0).
PSEUDO_LATLON_LIMIT_DEG = 0.5


@dataclass(frozen=True, slots=True, eq=False)
class LocalFrame:
    """Forward/inverse projection between WGS84 and a map's local metres.

    ``kind`` is ``"tmerc"`` (transverse Mercator, scale 1 at ``origin``), ``"utm31-origin"``
    (UTM zone 31 shifted so that lat/lon (0, 0) is (0, 0) — the frame of INTERACTION's
    ``*.osm_xy`` files and tracks) or ``"proj"`` (a map's own projection, e.g. an OpenDRIVE
    ``geoReference``: its metres are the file's coordinates; ``origin`` is then where local
    (0, 0) lies).
    """

    origin_lat_deg: float
    origin_lon_deg: float
    kind: str
    _fwd: Transformer
    _inv: Transformer
    _dx: float
    _dy: float

    @classmethod
    def tmerc(cls, origin_lat_deg: float, origin_lon_deg: float) -> LocalFrame:
        crs = (
            f"+proj=tmerc +lat_0={float(origin_lat_deg)!r} +lon_0={float(origin_lon_deg)!r} +k=1 "
            "+x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
        )
        fwd = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        inv = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
        return cls(float(origin_lat_deg), float(origin_lon_deg), "tmerc", fwd, inv, 0.0, 0.0)

    @classmethod
    def utm31_origin(cls) -> LocalFrame:
        fwd = Transformer.from_crs("EPSG:4326", "EPSG:32631", always_xy=True)
        inv = Transformer.from_crs("EPSG:32631", "EPSG:4326", always_xy=True)
        dx, dy = fwd.transform(0.0, 0.0)
        return cls(0.0, 0.0, "utm31-origin", fwd, inv, float(dx), float(dy))

    @classmethod
    def from_proj(cls, proj: str) -> LocalFrame:
        """The frame of a PROJ string (raises pyproj's ``CRSError`` when it is unusable)."""
        from pyproj import CRS

        crs = CRS.from_proj4(proj)
        if not crs.is_projected:
            raise ValueError(f"not a projected CRS: {proj}")
        fwd = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        inv = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
        lon0, lat0 = inv.transform(0.0, 0.0)
        if not (np.isfinite(lat0) and np.isfinite(lon0)):
            raise ValueError(f"projection has no inverse at (0, 0): {proj}")
        return cls(float(lat0), float(lon0), "proj", fwd, inv, 0.0, 0.0)

    def to_local(self, lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
        """WGS84 degrees (scalars or arrays) -> local (x_m, y_m) (float or arrays)."""
        x, y = self._fwd.transform(lon_deg, lat_deg)
        return np.subtract(x, self._dx), np.subtract(y, self._dy)

    def to_wgs84(self, x_m, y_m) -> tuple[np.ndarray, np.ndarray]:
        """Local metres (scalars or arrays) -> (lat_deg, lon_deg)."""
        lon, lat = self._inv.transform(np.add(x_m, self._dx), np.add(y_m, self._dy))
        return lat, lon
