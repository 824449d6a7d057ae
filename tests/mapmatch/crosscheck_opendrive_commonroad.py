"""Cross-check our OpenDRIVE lanes against CommonRoad Scenario Designer's converter.

Not part of the test suite (``commonroad-scenario-designer`` is heavy: Qt, SUMO, many
wheels); run it in its own environment, with this repository on the path::

    python3 -m venv /tmp/crvenv && /tmp/crvenv/bin/pip install commonroad-scenario-designer==0.8.5
    /tmp/crvenv/bin/python tests/mapmatch/crosscheck_opendrive_commonroad.py ../shared/data/maps/opendrive/*/*.xodr

For every file it converts with crdesigner (no reprojection: ``proj_string_odr=None``, so both
sides are in the file's metres) and reports, on roads outside junctions:

- ``pts``: the share of our sampled lane-centre points (every metre) within 0.10 m of a
  CommonRoad driving lanelet's centre line, and the same the other way round (``rev``);
- ``cnt``: the share of our lane pieces whose cross-section lane count (same-direction
  driving lanes side by side) equals the count along CommonRoad's same-direction
  adjacency at the piece's middle.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

DRIVEN = {
    "urban",
    "highway",
    "interstate",
    "country",
    "access_ramp",
    "exit_ramp",
    "driveWay",
    "unknown",
    "intersection",
    "mainCarriageWay",
    "shoulder_driving",
}


def main(paths: list[str]) -> int:
    import shapely
    from crdesigner.common.config.opendrive_config import open_drive_config
    from crdesigner.map_conversion.map_conversion_interface import opendrive_to_commonroad

    from mapmatch.lanegraph import LaneGraph
    from mapmatch.loading import read_raw_map

    open_drive_config.proj_string_odr = None
    print(f"{'file':<44} {'lanes':>5} {'pts<=0.10m':>10} {'rev':>7} {'cnt':>7}")
    for p in paths:
        raw = read_raw_map(p)
        g = LaneGraph(raw)
        try:
            sc = opendrive_to_commonroad(Path(p), odr_conf=open_drive_config)
        except Exception as e:  # the reference converter's own limits
            print(f"{Path(p).name:<44} {len(g.lanes):>5} crdesigner failed: {e}")
            continue
        net = sc.lanelet_network
        driven = [ll for ll in net.lanelets if {t.value for t in ll.lanelet_type} & DRIVEN]
        lines = [shapely.LineString(ll.center_vertices) for ll in driven]
        by_id = {ll.lanelet_id: ll for ll in driven}
        tree = shapely.STRtree(lines)
        junction_roads = {r.get("id") for r in _roads(p) if r.get("junction", "-1") != "-1"}
        near = total = 0
        cnt_ok = cnt_n = 0
        mine = []
        for ln in g.lanes:
            if ln.id.split(":")[0] in junction_roads:
                continue
            c = ln.raw.centerline_m
            mine.append(shapely.LineString(c))
            pts = shapely.points(c)
            idx = tree.query_nearest(pts, return_distance=True)
            d = np.full(len(c), np.inf)
            d[idx[0][0]] = idx[1]
            near += int((d <= 0.10).sum())
            total += len(c)
            # lane count at the middle
            mid = shapely.Point(c[len(c) // 2])
            j, dist = tree.query_nearest(mid, return_distance=True)
            if len(j) and dist[0] < 0.5:
                ll = driven[int(j[0])]
                n = 1
                for side in ("adj_left", "adj_right"):
                    cur, seen = ll, {ll.lanelet_id}
                    while getattr(cur, side) in by_id and getattr(cur, side + "_same_direction"):
                        cur = by_id[getattr(cur, side)]
                        if cur.lanelet_id in seen:
                            break
                        seen.add(cur.lanelet_id)
                        n += 1
                x, y = c[len(c) // 2]
                cnt_ok += int(len(g.cross_section(ln, float(x), float(y))) == n)
                cnt_n += 1
        mtree = shapely.STRtree(mine) if mine else None
        rn = rt = 0
        for line in lines if mtree is not None else []:
            pts = shapely.line_interpolate_point(line, np.arange(0, line.length, 1.0))
            if not len(pts):
                continue
            # only CommonRoad points on roads we compared (not in junctions)
            i, d = mtree.query_nearest(pts, return_distance=True)
            keep = d < 2.0
            rn += int((d[keep] <= 0.10).sum())
            rt += int(keep.sum())
        name = Path(p).parent.name + "/" + Path(p).name
        print(
            f"{name:<44} {len(g.lanes):>5} {near / max(total, 1):>10.4f} "
            f"{rn / max(rt, 1):>7.4f} {cnt_ok / max(cnt_n, 1):>7.4f}"
        )
    return 0


def _roads(path: str):
    import xml.etree.ElementTree as ET

    return ET.parse(path).getroot().findall("road")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
