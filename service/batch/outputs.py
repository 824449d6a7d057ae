"""Writers for corrected drives: CSV, GeoJSON, GPX and a PNG plot.

The CSV has one row per input fix, in time order, whether or not it could be corrected
(unmatched or unusable fixes have empty corrected fields, ``accepted = 0`` and a
``note``). Columns: the issue's ``timestamp, lat, lon, corrected_lat, corrected_lon,
lane_from_left, lane_count, lane_id, road_id, confidence, accepted`` followed by
``lateral_correction_m`` (> 0: moved left of travel), ``map_precision`` (``surveyed`` or
``approximate``: OpenStreetMap lanes are synthesised from a centre line, so the corrected
position is lane-centred, not surveyed), the per-frame decision without the offline HMM
(``frame_lane_from_left, frame_lat, frame_lon, frame_accepted, frame_confidence``: what
``POST /localize`` answers for that frame alone, so that ``lanenav score`` can show the
HMM's gain and the reliability of the service's ``confidence``), ``image`` and ``note``.
``timestamp`` is written as the input wrote it (an ISO 8601 text stays one; numbers and
assumed times are seconds).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

CSV_COLUMNS = (
    "timestamp",
    "lat",
    "lon",
    "corrected_lat",
    "corrected_lon",
    "lane_from_left",
    "lane_count",
    "lane_id",
    "road_id",
    "confidence",
    "accepted",
    "lateral_correction_m",
    "map_precision",
    "frame_lane_from_left",
    "frame_lat",
    "frame_lon",
    "frame_accepted",
    "frame_confidence",
    "image",
    "note",
)


@dataclass(frozen=True, slots=True)
class CorrectedFix:
    """One output row. Positions WGS84 degrees; ``confidence`` is the forward-backward
    posterior of the decoded (carriageway, lane) state in [0, 1]; ``accepted`` says the
    correction is trusted (matched and ``confidence`` over the threshold). ``frame_*``:
    the per-frame decision of the service's composition, without the offline HMM
    (``frame_confidence``: its posterior of ``frame_lane_from_left``). ``time_text``: the
    input's own time text, written instead of ``t_s`` when given."""

    row: int
    t_s: float | None
    lat_deg: float | None
    lon_deg: float | None
    corrected_lat_deg: float | None = None
    corrected_lon_deg: float | None = None
    lane_from_left: int | None = None
    lane_count: int | None = None
    lane_id: str | None = None
    road_id: str | None = None
    confidence: float | None = None
    accepted: bool = False
    lateral_correction_m: float | None = None
    frame_lane_from_left: int | None = None
    frame_lat_deg: float | None = None
    frame_lon_deg: float | None = None
    frame_accepted: bool | None = None
    image: str | None = None
    note: str | None = None
    map_precision: str | None = None
    frame_confidence: float | None = None
    time_text: str | None = None


def _fmt(v: object, digits: int | None = None) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return f"{v:.{digits}f}" if digits is not None else repr(v)
    return str(v)


def write_csv(path: str | Path, rows: Sequence[CorrectedFix]) -> None:
    """Write the corrected CSV (see the module docstring for the columns)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            w.writerow(
                [
                    r.time_text if r.time_text is not None else _fmt(r.t_s, 3),
                    _fmt(r.lat_deg, 8),
                    _fmt(r.lon_deg, 8),
                    _fmt(r.corrected_lat_deg, 8),
                    _fmt(r.corrected_lon_deg, 8),
                    _fmt(r.lane_from_left),
                    _fmt(r.lane_count),
                    _fmt(r.lane_id),
                    _fmt(r.road_id),
                    _fmt(r.confidence, 4),
                    _fmt(r.accepted),
                    _fmt(r.lateral_correction_m, 3),
                    _fmt(r.map_precision),
                    _fmt(r.frame_lane_from_left),
                    _fmt(r.frame_lat_deg, 8),
                    _fmt(r.frame_lon_deg, 8),
                    _fmt(r.frame_accepted),
                    _fmt(r.frame_confidence, 4),
                    _fmt(r.image),
                    _fmt(r.note),
                ]
            )


def _raw(rows: Sequence[CorrectedFix]) -> list[CorrectedFix]:
    return [r for r in rows if r.lat_deg is not None and r.lon_deg is not None]


def _corr(rows: Sequence[CorrectedFix]) -> list[CorrectedFix]:
    return [r for r in rows if r.corrected_lat_deg is not None]


def write_geojson(path: str | Path, rows: Sequence[CorrectedFix]) -> None:
    """FeatureCollection: the raw and the corrected track as LineStrings (``track`` =
    ``raw``/``corrected``) and one Point per corrected fix with its lane and confidence."""
    raw, cor = _raw(rows), _corr(rows)
    feats: list[dict] = [
        {
            "type": "Feature",
            "properties": {"track": "raw", "fixes": len(raw)},
            "geometry": {
                "type": "LineString",
                "coordinates": [[r.lon_deg, r.lat_deg] for r in raw],
            },
        },
        {
            "type": "Feature",
            "properties": {"track": "corrected", "fixes": len(cor)},
            "geometry": {
                "type": "LineString",
                "coordinates": [[r.corrected_lon_deg, r.corrected_lat_deg] for r in cor],
            },
        },
    ]
    for r in cor:
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    "timestamp": r.t_s,
                    "lane_from_left": r.lane_from_left,
                    "lane_count": r.lane_count,
                    "lane_id": r.lane_id,
                    "road_id": r.road_id,
                    "confidence": r.confidence,
                    "accepted": r.accepted,
                },
                "geometry": {
                    "type": "Point",
                    "coordinates": [r.corrected_lon_deg, r.corrected_lat_deg],
                },
            }
        )
    Path(path).write_text(json.dumps({"type": "FeatureCollection", "features": feats}))


def _iso(t_s: float | None) -> str | None:
    # GPX wants absolute times; a track on its own clock (small numbers) gets none
    if t_s is None or t_s < 1e8:
        return None
    return datetime.fromtimestamp(t_s, UTC).isoformat().replace("+00:00", "Z")


def write_gpx(path: str | Path, rows: Sequence[CorrectedFix]) -> None:
    """GPX 1.1 with two tracks, ``raw`` and ``corrected``."""

    def trk(name: str, pts: list[tuple[float, float, float | None]]) -> str:
        body = []
        for lat, lon, t in pts:
            iso = _iso(t)
            time_el = f"<time>{iso}</time>" if iso else ""
            body.append(f'<trkpt lat="{lat:.8f}" lon="{lon:.8f}">{time_el}</trkpt>')
        return f"<trk><name>{escape(name)}</name><trkseg>{''.join(body)}</trkseg></trk>"

    raw = [(r.lat_deg, r.lon_deg, r.t_s) for r in _raw(rows)]
    cor = [(r.corrected_lat_deg, r.corrected_lon_deg, r.t_s) for r in _corr(rows)]
    Path(path).write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<gpx version="1.1" creator="lanenav" xmlns="http://www.topografix.com/GPX/1/1">'
        + trk("raw", raw)
        + trk("corrected", cor)
        + "</gpx>\n"
    )


#: Colours of the plot: the two tracks differ by colour, never by lane.
RAW_COLOUR = "tab:orange"
CORRECTED_COLOUR = "tab:blue"
#: Longest side over shortest side of the plot's view: a longer drive keeps this shape
#: (equal aspect) and the figure follows it instead of squashing the drive into a square.
MAX_VIEW_RATIO = 3.0


@dataclass(frozen=True, slots=True)
class PlotView:
    """What the plot shows: the box ``lo``..``hi`` (local metres, equal aspect) around the
    fixes and the figure size in inches that has the box's shape."""

    lo: np.ndarray
    hi: np.ndarray
    figsize_in: tuple[float, float]


def plot_view(points_m: np.ndarray, area_in2: float = 81.0) -> PlotView:
    """The view of :func:`write_plot` for fixes ``(N, 2)``: their box with a margin of
    15 % (at least 20 m), its shorter side widened only as far as a width:height ratio of
    :data:`MAX_VIEW_RATIO` needs, and a figure of about ``area_in2`` square inches with the
    same ratio (so a 5 km drive east is a wide figure, not a dot in a square)."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 2)
    if not len(pts):
        pts = np.zeros((1, 2))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = np.maximum(0.15 * (hi - lo), 20.0)
    lo, hi = lo - pad, hi + pad
    size = hi - lo
    ratio = float(size[0] / size[1])
    clamped = min(max(ratio, 1.0 / MAX_VIEW_RATIO), MAX_VIEW_RATIO)
    # widen the shorter side (never shrink: every fix stays in view) to the clamped ratio
    want = np.array([max(size[0], clamped * size[1]), max(size[1], size[0] / clamped)])
    mid = 0.5 * (lo + hi)
    lo, hi = mid - 0.5 * want, mid + 0.5 * want
    r = float(want[0] / want[1])
    h = (area_in2 / r) ** 0.5
    return PlotView(lo, hi, (min(18.0, max(4.0, h * r)) + 0.6, min(18.0, max(4.0, h)) + 0.6))


def _latlon_grid(ax, rows, to_local, view: PlotView) -> None:
    """Lines of constant latitude and longitude (no basemap), labelled at their ends."""
    lat = [r.lat_deg for r in rows if r.lat_deg is not None]
    lon = [r.lon_deg for r in rows if r.lon_deg is not None]
    if not lat:
        return
    span = max(max(lat) - min(lat), max(lon) - min(lon), 1e-5)
    step = 10.0 ** np.floor(np.log10(span / 2))
    pad = 2 * span + step
    for kind, values, lo_, hi_ in (
        ("lat", np.arange(np.floor((min(lat) - pad) / step), np.ceil((max(lat) + pad) / step) + 1) * step, min(lon) - pad, max(lon) + pad),
        ("lon", np.arange(np.floor((min(lon) - pad) / step), np.ceil((max(lon) + pad) / step) + 1) * step, min(lat) - pad, max(lat) + pad),
    ):  # fmt: skip
        other = np.linspace(lo_, hi_, 50)
        digits = max(0, int(-np.log10(step)) + 1)
        for v in values:
            ll = [(v, o) if kind == "lat" else (o, v) for o in other]
            xy = np.array([to_local(a, b) for a, b in ll])
            inside = np.all((xy >= view.lo) & (xy <= view.hi), axis=1)
            if not inside.any():
                continue
            ax.plot(xy[:, 0], xy[:, 1], color="0.82", lw=0.5, ls="--", zorder=0)
            x, y = xy[np.flatnonzero(inside)[-1]]
            ax.annotate(f"{kind} {v:.{digits}f}", (x, y), fontsize=6, color="0.5",
                        ha="right", va="bottom", zorder=0)  # fmt: skip


def write_plot(
    path: str | Path,
    rows: Sequence[CorrectedFix],
    to_local: Callable[[float, float], tuple[float, float]],
    lane_polylines_m: Sequence[np.ndarray],
    title: str = "",
    latlon_grid: bool = False,
) -> list[str]:
    """PNG of the map's lane boundaries around the drive (grey, local metres) with the
    raw track (orange crosses) and the corrected track (blue dots): the two differ by
    colour, not by lane. A thin line joins each raw fix to its correction; black rings
    mark fixes that had a camera frame, red rings corrections that are not ``accepted``
    (confidence under the threshold); start and end markers and arrows give the direction
    of travel. The axes have equal aspect and follow the drive (:func:`plot_view`);
    ``latlon_grid`` adds lines of constant latitude and longitude (no basemap).
    ``to_local(lat, lon) -> (x_m, y_m)`` is the map's frame. Returns the legend's labels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    raw = _raw(rows)
    cor = _corr(rows)
    raw_xy = np.array([to_local(r.lat_deg, r.lon_deg) for r in raw]).reshape(-1, 2)
    cor_xy = np.array([to_local(r.corrected_lat_deg, r.corrected_lon_deg) for r in cor]).reshape(
        -1, 2
    )
    view = plot_view(np.vstack([raw_xy, cor_xy]))
    lo, hi = view.lo, view.hi
    fig, ax = plt.subplots(figsize=view.figsize_in, dpi=110)
    if latlon_grid:
        _latlon_grid(ax, rows, to_local, view)
    ax.add_collection(
        LineCollection(
            [ln for ln in lane_polylines_m if len(ln) > 1], colors="0.72", lw=0.6, zorder=1
        )
    )
    # raw -> corrected connectors (the correction each fix got)
    by_row = {r.row: xy for r, xy in zip(raw, raw_xy, strict=True)}
    links = [(by_row[r.row], xy) for r, xy in zip(cor, cor_xy, strict=True) if r.row in by_row]
    if links:
        ax.add_collection(LineCollection(links, colors="0.35", lw=0.4, alpha=0.7, zorder=2))
    if len(raw_xy):
        ax.plot(raw_xy[:, 0], raw_xy[:, 1], color=RAW_COLOUR, lw=0.5, alpha=0.6, zorder=2)
        ax.scatter(raw_xy[:, 0], raw_xy[:, 1], s=10, c=RAW_COLOUR, marker="x", zorder=3,
                   label="raw GNSS fix")  # fmt: skip
    track = cor_xy if len(cor_xy) >= 2 else raw_xy
    if len(cor_xy):
        ax.plot(cor_xy[:, 0], cor_xy[:, 1], color=CORRECTED_COLOUR, lw=0.8, zorder=3)
        ax.scatter(cor_xy[:, 0], cor_xy[:, 1], s=12, c=CORRECTED_COLOUR, zorder=4,
                   label="corrected fix")  # fmt: skip
        framed = np.array([r.frame_accepted is not None for r in cor])
        if framed.any():
            ax.scatter(cor_xy[framed, 0], cor_xy[framed, 1], s=42, facecolors="none",
                       edgecolors="k", lw=0.5, zorder=4, label="had a camera frame")  # fmt: skip
        low = np.array([not r.accepted for r in cor])
        if low.any():
            ax.scatter(cor_xy[low, 0], cor_xy[low, 1], s=80, facecolors="none",
                       edgecolors="red", lw=1.2, zorder=5, label="low confidence")  # fmt: skip
    if len(track) >= 2:
        # direction of travel: a few arrows spread along the drive
        k = np.unique(np.linspace(0, len(track) - 2, min(8, len(track) - 1)).astype(int))
        d = track[k + 1] - track[k]
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        size = 0.035 * float(min(hi - lo))  # arrows of a fixed share of the view
        ax.quiver(track[k, 0], track[k, 1], d[:, 0] * size, d[:, 1] * size, angles="xy",
                  scale_units="xy", scale=1.0, color="0.15", width=0.003, zorder=5)  # fmt: skip
    if len(track):
        ax.scatter(*track[0], s=110, marker="o", facecolors="none", edgecolors="green", lw=2,
                   zorder=6, label="start")  # fmt: skip
        ax.scatter(*track[-1], s=120, marker="s", facecolors="none", edgecolors="purple", lw=2,
                   zorder=6, label="end")  # fmt: skip
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m, map frame)")
    ax.set_ylabel("y north (m, map frame)")
    ax.set_title(title or "raw and corrected track")
    legend = ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return [t.get_text() for t in legend.get_texts()]
