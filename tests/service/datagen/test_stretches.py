"""Map stretches for training scenes: held-out maps, stretch invariants, the bank.

The invariants are checked with code independent of ``service.datagen`` and ``mapmatch.carriageway`` (shapely foot
points, a fresh ``HDMap.match``, the model's ``lane_labels``) and, where it can tell, the
``lanelet2`` library's routing graph.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from mapmatch import carriageway, load_map
from mapmatch.polyline import lateral_offsets_m
from model.synth.labels import lane_labels
from service.datagen import bank as stretch_bank
from service.datagen import maps
from service.datagen import stretches as sampling

SMALL_TRAIN = "lanelet2/tactics2d_levelx/H_1_highD_DEU.osm"  # 3 + 3 lane highway, 6 lanelets
MERGE_TRAIN = "lanelet2/interaction/maps/DR_CHN_Merging_ZS0.osm"  # merges, 2-4 lanes
RESERVED = "lanelet2/fzi_lanelet2/mapping_example.osm"  # Karlsruhe, junctions, 1-4 lanes


def _need(rel: str) -> Path:
    p = maps.MAPS_ROOT / rel
    if not p.is_file():
        pytest.skip(f"{p} not available (../shared absent)")
    return p


_MAPS: dict[str, object] = {}


def _map(rel: str):
    if rel not in _MAPS:
        _MAPS[rel] = load_map(_need(rel))
    return _MAPS[rel]


def _angle_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _heading_deg(d: np.ndarray) -> float:
    return math.degrees(math.atan2(d[0], d[1])) % 360.0


def _crossing_m(line: np.ndarray, pos: np.ndarray, fwd: np.ndarray, right: np.ndarray) -> float:
    """Signed offset (> 0 right) of the polyline's crossing of the cross-section (50 m to
    each side of ``pos``) nearest to ``pos``; shapely's intersection, not ours."""
    xs = shapely.LineString([pos - 50.0 * right, pos + 50.0 * right])
    hit = shapely.get_coordinates(xs.intersection(shapely.LineString(line[:, :2])))
    assert len(hit), "boundary does not cross the pose's cross-section"
    lat = (hit - pos) @ right
    return float(lat[np.argmin(np.abs(lat))])


# ---------------------------------------------------------------- which maps train


def test_training_maps__exclude_the_reserved_evaluation_maps() -> None:
    if not (maps.MAPS_ROOT / "lanelet2").is_dir():
        pytest.skip("../shared maps absent")
    names = {maps.map_name(p) for p in maps.TRAINING_MAPS}
    assert {maps.map_name(p) for p in maps.EVAL_MAPS} == set(maps.RESERVED_FOR_EVAL)
    assert names.isdisjoint(maps.RESERVED_FOR_EVAL)
    reserved_bytes = {p.read_bytes() for p in maps.EVAL_MAPS}
    assert all(p.read_bytes() not in reserved_bytes for p in maps.TRAINING_MAPS)
    # every other Lanelet2 map trains, once per distinct file
    every = {maps.map_name(p) for p in (maps.MAPS_ROOT / "lanelet2").rglob("*.osm")}
    assert names <= every - set(maps.RESERVED_FOR_EVAL)
    contents = [p.read_bytes() for p in maps.TRAINING_MAPS]
    assert len(set(contents)) == len(contents)
    distinct = {
        (maps.MAPS_ROOT / n).read_bytes() for n in every - set(maps.RESERVED_FOR_EVAL)
    } - reserved_bytes
    assert set(contents) == distinct
    assert SMALL_TRAIN in names and len(names) >= 30


def test_training_maps__renamed_copy_of_a_reserved_map_is_held_out(tmp_path: Path) -> None:
    def put(rel: str, text: str) -> Path:
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
        return p

    put(maps.RESERVED_FOR_EVAL[0], "<osm>karlsruhe</osm>")
    put(maps.RESERVED_FOR_EVAL[1], "<osm>lane change</osm>")
    put("lanelet2/elsewhere/copy_of_et0.osm", "<osm>lane change</osm>")
    keep = put("lanelet2/a/train.osm", "<osm>train</osm>")
    put("lanelet2/b/train_again.osm", "<osm>train</osm>")  # same road twice: once
    put("lanelet2/a/notes.txt", "not a map")
    assert maps.training_maps(tmp_path) == (keep,)
    assert [maps.map_name(p, tmp_path) for p in maps.eval_maps(tmp_path)] == list(
        maps.RESERVED_FOR_EVAL[:2]
    )
    assert maps.training_maps(tmp_path / "absent") == ()


# ---------------------------------------------------------------- stretch invariants


def test_marking_kind__lanelet2_line_types() -> None:
    cases = {
        "line_thin:dashed": "dashed",
        "line_thick:solid": "solid",
        "line_thin:solid_solid": "double_solid",
        "line_thin:solid_dashed": "solid_dashed",
        "line_thin:dashed_solid": "dashed_solid",
        "line_thin": "solid",
        "curbstone:high": "none",
        "road_border": "none",
        "virtual": "none",
        "": "none",
    }
    assert {k: carriageway.marking_kind(k) for k in cases} == cases


def test_sample_stretches__known_three_lane_road(hdmap) -> None:
    """The 3-lane, 3.5 m, 400 m road heading north of ``tests/service/conftest.py``."""
    stretches = sampling.sample_stretches(hdmap, 24, np.random.default_rng(2), name="road3")
    assert len(stretches) == 24
    assert {st.ego_lane for st in stretches} == {0, 1, 2}
    centre = hdmap.lane_geometry("2001").centerline_m  # the middle lane's centre
    x0, (y0, y1) = centre[0, 0], (centre[0, 1], centre[-1, 1])
    assert y1 - y0 == pytest.approx(400.0, abs=0.5)
    for st in stretches:
        x, y = st.position_m - (x0, 0.0)
        assert st.lane_count == 3 and st.map_name == "road3"
        assert st.ego_lane == int((x + 5.25) // 3.5)
        assert x == pytest.approx(-3.5 + 3.5 * st.ego_lane, abs=0.05)
        assert _angle_deg(st.heading_deg, 0.0) < 0.5
        assert st.markings == ("solid", "dashed", "dashed", "solid")
        assert st.other_boundaries_m == ()  # one-way road
        offs = lateral_offsets_m(st.boundaries_m, st.position_m, st.heading_deg)  # + left
        np.testing.assert_allclose(x - offs, [-5.25, -1.75, 1.75, 5.25], atol=0.05)
        for b in st.boundaries_m:
            assert b[0, 1] == pytest.approx(max(y - 10.0, y0), abs=0.05)
            assert b[-1, 1] == pytest.approx(min(y + 150.0, y1), abs=0.05)


@pytest.mark.parametrize("rel", [SMALL_TRAIN, MERGE_TRAIN, RESERVED])
def test_sample_stretches__geometry_and_labels_agree_with_the_map(rel: str) -> None:
    from mapmatch import GnssFix
    from model.synth.camera import Camera
    from model.synth.scene import MARKING_KINDS, scene_from_polylines

    hdmap = _map(rel)
    stretches = sampling.sample_stretches(hdmap, 40, np.random.default_rng(7), name=rel)
    assert len(stretches) == 40
    for st in stretches:
        assert st.map_name == rel and 0 <= st.ego_lane < st.lane_count
        assert len(st.boundaries_m) == st.lane_count + 1 == len(st.markings)
        assert set(st.markings) <= set(MARKING_KINDS)
        assert len(st.other_boundaries_m) == len(st.other_markings)
        pos = st.position_m
        # on the ego lane's centreline, heading along it
        cl = hdmap.lane_geometry(st.lane_id).centerline_m
        line = shapely.LineString(cl)
        assert line.distance(shapely.Point(*pos)) < 1e-6
        s = line.project(shapely.Point(*pos))
        a = np.array(line.interpolate(max(s - 0.5, 0.0)).coords[0])
        b = np.array(line.interpolate(min(s + 0.5, line.length)).coords[0])
        assert _angle_deg(_heading_deg(b - a), st.heading_deg) < 5.0
        lat, lon = hdmap.to_wgs84(*pos)
        assert (lat, lon) == pytest.approx((st.lat_deg, st.lon_deg), abs=1e-9)
        # left to right: where the boundaries cross the line square to the heading through
        # the pose (> 0 right of travel), the offsets increase and the ego lane's two
        # boundaries straddle the pose; each boundary runs forward there
        h = math.radians(st.heading_deg)
        fwd, right = np.array([math.sin(h), math.cos(h)]), np.array([math.cos(h), -math.sin(h)])
        offs = [_crossing_m(bnd, pos, fwd, right) for bnd in st.boundaries_m]
        assert np.all(np.diff(offs) > 1.5), offs
        assert np.all(np.diff(offs) < 9.5), offs
        assert offs[st.ego_lane] < 0 < offs[st.ego_lane + 1]
        for bnd in st.boundaries_m:
            bl = shapely.LineString(bnd[:, :2])
            sb = bl.project(shapely.Point(*pos))
            p0 = np.array(bl.interpolate(max(sb - 1.0, 0.0)).coords[0])
            p1 = np.array(bl.interpolate(min(sb + 1.0, bl.length)).coords[0])
            assert np.dot(p1 - p0, fwd) > 0.7 * np.linalg.norm(p1 - p0)
        # the map's cross-section at the pose, asked afresh
        m = hdmap.match(GnssFix(lat, lon, heading_deg=st.heading_deg, accuracy_m=0.5))
        ids = [lane.id for lane in m.lanes]
        assert (ids.index(st.lane_id), m.lane_count) == (st.ego_lane, st.lane_count)
        # the renderer's own geometric labels on these boundaries
        scene = scene_from_polylines(list(st.boundaries_m), list(st.markings))
        cam = Camera.from_pose(np.array([*pos, 1.3]), st.heading_deg, 2.0, 0.0, 70.0, (96, 64))
        g = lane_labels(scene, cam)
        assert (g["left"], g["right"]) == (st.ego_lane, st.lane_count - 1 - st.ego_lane)
        # opposite lines lie beside the carriageway, outside it
        for ob in st.other_boundaries_m:
            o = _crossing_m(ob, pos, fwd, right)
            assert o < offs[0] or o > offs[-1]


def test_sample_stretches__multi_lane_roads_give_every_ego_lane() -> None:
    st = sampling.sample_stretches(_map(SMALL_TRAIN), 60, np.random.default_rng(0))
    assert {s.lane_count for s in st} == {3}
    assert {s.ego_lane for s in st} == {0, 1, 2}
    # the other carriageway of the highway is beside every pose
    assert all(len(s.other_boundaries_m) >= 2 for s in st)


def test_sample_stretches__stretch_reaches_ahead_and_behind() -> None:
    ahead, behind = [], []
    for st in sampling.sample_stretches(_map(SMALL_TRAIN), 10, np.random.default_rng(1)):
        h = math.radians(st.heading_deg)
        fwd = np.array([math.sin(h), math.cos(h)])
        along = [(b[:, :2] - st.position_m) @ fwd for b in st.boundaries_m]
        # highD boundaries are two vertices ~400 m apart: cut at exactly 150 m ahead and
        # 10 m behind along the (straight) road, where the map reaches that far
        assert all(a.max() <= 150.0 + 1e-6 and a.min() >= -10.0 - 1e-6 for a in along)
        assert all(a.max() > 5.0 and a.min() < -0.5 for a in along)
        ahead.append(min(a.max() for a in along))
        behind.append(max(a.min() for a in along))
    assert max(ahead) == pytest.approx(150.0, abs=1e-6)
    assert min(behind) == pytest.approx(-10.0, abs=1e-6)
    assert min(ahead) < 100.0  # poses near the map's end: shorter stretch, not a made-up one


def test_sample_stretches__unpainted_lane_divisions(tmp_path: Path) -> None:
    from mapmatch import HDMap
    from tests.service.conftest import write_road_osm

    text = write_road_osm(tmp_path / "road.osm").read_text()
    dashed = '<tag k="type" v="line_thin"/><tag k="subtype" v="dashed"/>'
    assert dashed in text
    (tmp_path / "virtual.osm").write_text(text.replace(dashed, '<tag k="type" v="virtual"/>'))
    hdmap = HDMap.load(tmp_path / "virtual.osm")
    assert sampling.sample_stretches(hdmap, 5, np.random.default_rng(0), max_tries=50) == []
    kept = sampling.sample_stretches(hdmap, 5, np.random.default_rng(0), marked_divisions=False)
    assert [st.markings for st in kept] == [("solid", "none", "none", "solid")] * 5


def test_sample_stretches__deterministic_for_a_seed() -> None:
    hdmap = _map(MERGE_TRAIN)
    a = sampling.sample_stretches(hdmap, 15, np.random.default_rng(5))
    b = sampling.sample_stretches(hdmap, 15, np.random.default_rng(5))
    c = sampling.sample_stretches(hdmap, 15, np.random.default_rng(6))
    assert all(_same(x, y) for x, y in zip(a, b, strict=True))
    assert not all(_same(x, y) for x, y in zip(a, c, strict=True))


def test_sample_stretches__rejections_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="service.datagen.stretches"):
        sampling.sample_stretches(_map(RESERVED), 20, np.random.default_rng(0), name="fzi")
    (line,) = [r.getMessage() for r in caplog.records if r.getMessage().startswith("fzi:")]
    assert "20 stretches from" in line and "% rejected" in line


def test_sample_stretches__bad_count() -> None:
    with pytest.raises(ValueError, match="count"):
        sampling.sample_stretches(object(), -1, np.random.default_rng(0))


# ---------------------------------------------------------------- lanelet2 cross-check


def test_sample_stretches__lanelet2_routing_graph_agrees() -> None:
    lanelet2 = pytest.importorskip("lanelet2")
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector

    from mapmatch import GnssFix

    path = _need(RESERVED)
    hdmap = _map(RESERVED)
    lmap, _errors = lanelet2.io.loadRobust(
        str(path), LocalCartesianProjector(Origin(*hdmap.origin_latlon))
    )
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lmap, rules)

    def key(ll) -> str:
        return f"{ll.id}:inv" if ll.inverted() else str(ll.id)

    full = 0
    stretches = sampling.sample_stretches(hdmap, 80, np.random.default_rng(11))
    for st in stretches:
        lid, _, inv = st.lane_id.partition(":")
        ll = lmap.laneletLayer[int(lid)]
        ll = ll.invert() if inv else ll
        row = [key(x) for x in graph.besides(ll)]  # lanelet2's neighbours, left to right
        e2 = row.index(st.lane_id)
        m = hdmap.match(GnssFix(st.lat_deg, st.lon_deg, heading_deg=st.heading_deg))
        ours = [lane.id for lane in m.lanes]
        # Lanelet2 relates only lanelets that share a whole boundary, so its row is a
        # contiguous part of our cross-section, aligned at the ego lane ...
        lo = st.ego_lane - e2
        assert lo >= 0 and ours[lo : lo + len(row)] == row, (st.lane_id, ours, row)
        full += (e2, len(row)) == (st.ego_lane, st.lane_count)
    # ... and all of it on most poses (the rest are neighbours split at other stations).
    assert full >= 0.6 * len(stretches)


# ---------------------------------------------------------------- the bank


def _same(a, b) -> bool:
    arrays = ("position_m",)
    tuples = ("boundaries_m", "other_boundaries_m")
    for f in a.__slots__:
        x, y = getattr(a, f), getattr(b, f)
        if f in arrays:
            if x.dtype != y.dtype or not np.array_equal(x, y):
                return False
        elif f in tuples:
            if len(x) != len(y) or not all(
                u.shape == v.shape and u.dtype == v.dtype and np.array_equal(u, v)
                for u, v in zip(x, y, strict=True)
            ):
                return False
        elif f in ("lat_deg", "lon_deg") and math.isnan(x) and math.isnan(y):
            continue
        elif x != y or type(x) is not type(y):
            return False
    return True


def test_bank__round_trip_is_exact_without_pickle(tmp_path: Path) -> None:
    from model.synth.scene import RoadStretch

    rng = np.random.default_rng(0)
    made = [
        RoadStretch(
            boundaries_m=(
                rng.normal(size=(5, 2)),
                rng.normal(size=(3, 3)),
                rng.normal(size=(2, 2)),
            ),
            markings=("solid", "dashed", "none"),
            position_m=rng.normal(size=2),
            heading_deg=123.456789,
            ego_lane=1,
            lane_count=2,
            lane_id="45404:inv",
            lat_deg=49.0123456789,
            lon_deg=8.41,
            map_name="lanelet2/x/ünïcode.osm",
            other_boundaries_m=(rng.normal(size=(4, 2)),),
            other_markings=("double_solid",),
        ),
        RoadStretch(
            boundaries_m=(rng.normal(size=(2, 2)), rng.normal(size=(7, 2))),
            markings=("solid_dashed", "dashed_solid"),
            position_m=np.zeros(2),
            heading_deg=0.0,
            ego_lane=0,
            lane_count=1,
        ),
    ]
    stretch_bank.save_bank(tmp_path / "b.npz", made)
    with np.load(tmp_path / "b.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    back = stretch_bank.load_bank(tmp_path / "b.npz")
    assert len(back) == 2 and all(_same(a, b) for a, b in zip(made, back, strict=True))
    stretch_bank.save_bank(tmp_path / "empty.npz", [])
    assert stretch_bank.load_bank(tmp_path / "empty.npz") == []


def test_bank__real_maps_round_trip_deterministic(tmp_path: Path) -> None:
    paths = [_need(SMALL_TRAIN), _need(MERGE_TRAIN)]
    bank = stretch_bank.build_stretch_bank(paths, 8, seed=3)
    assert [s.map_name for s in bank] == [SMALL_TRAIN] * 8 + [MERGE_TRAIN] * 8
    again = stretch_bank.build_stretch_bank(paths, 8, seed=3)
    assert all(_same(a, b) for a, b in zip(bank, again, strict=True))
    # a map's stretches do not depend on which other maps are in the bank
    alone = stretch_bank.build_stretch_bank(paths[1:], 8, seed=3)
    assert all(_same(a, b) for a, b in zip(bank[8:], alone, strict=True))
    other = stretch_bank.build_stretch_bank(paths, 8, seed=4)
    assert not all(_same(a, b) for a, b in zip(bank, other, strict=True))
    stretch_bank.save_bank(tmp_path / "bank.npz", bank)
    back = stretch_bank.load_bank(tmp_path / "bank.npz")
    assert len(back) == len(bank) and all(_same(a, b) for a, b in zip(bank, back, strict=True))


def test_bank__skips_unloadable_maps(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    bad = tmp_path / "broken.osm"
    bad.write_text("<osm><node id='1'")
    with caplog.at_level(logging.WARNING, logger="service.datagen.bank"):
        bank = stretch_bank.build_stretch_bank([bad, _need(SMALL_TRAIN)], 3, seed=0)
    assert [s.map_name for s in bank] == [SMALL_TRAIN] * 3
    assert any("skipping map broken.osm" in r.getMessage() for r in caplog.records)


def test_cached_bank__reuses_and_rebuilds(tmp_path: Path) -> None:
    paths = [_need(SMALL_TRAIN)]
    f = tmp_path / "cache" / "bank.npz"
    first = stretch_bank.cached_bank(f, paths, per_map=4, seed=1)
    stamp = f.stat().st_mtime_ns
    second = stretch_bank.cached_bank(f, paths, per_map=4, seed=1)
    assert f.stat().st_mtime_ns == stamp  # read, not rebuilt
    assert all(_same(a, b) for a, b in zip(first, second, strict=True))
    third = stretch_bank.cached_bank(f, paths, per_map=5, seed=1)
    assert len(third) == 5 and f.stat().st_mtime_ns != stamp
    f.write_bytes(b"not a bank")
    assert len(stretch_bank.cached_bank(f, paths, per_map=5, seed=1)) == 5


def test_cli_map_bank__writes_a_bank_and_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from service.cli import main

    out = tmp_path / "bank.npz"
    rc = main(["map-bank", "--out", str(out), "--maps", str(_need(SMALL_TRAIN)), "--per-map", "3"])
    assert rc == 0 and len(stretch_bank.load_bank(out)) == 3
    assert "3 stretches from 1 of 1 maps" in capsys.readouterr().out
    assert main(["map-bank", "--out", str(out), "--maps", "nope.osm"]) == 2
    assert main(["map-bank", "--out", str(out), "--per-map", "0"]) == 2
    assert "no such map file" in capsys.readouterr().err
