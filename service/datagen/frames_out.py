"""Synthetic frames written to a folder with their labels: what ``lanenav synth`` makes.

:func:`map_sources` samples the stretches of the HD maps the frames draw their road
geometry from; :func:`frame_maker` renders frame ``i`` of a split (from the generator's
own roads, or from those stretches in turn); :func:`write_frames` writes ``count`` of them
as JPEGs (and ``<frame>.lanes.png`` dense labels) with ``labels.jsonl`` last, into a
temporary folder moved into place at the end, so a folder with ``labels.jsonl`` is
complete.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mapmatch import load_map
from model.synth.dataset import camera_of, render_frame, render_setup, sample_map_setup
from model.synth.preview import annotate, contact_sheet, overlay_lanes
from model.synth.scene import RoadStretch
from model.synth.splits import frame_rng
from model.synth.visibility import Visibility, frame_visibility
from service.datagen.errors import DatagenError
from service.datagen.maps import map_name
from service.datagen.stretches import sample_stretches

#: (image, labels dict, projected lines, dense lane map or None) of one frame.
Frame = tuple[np.ndarray, dict[str, Any], Any, np.ndarray | None]


@dataclass(frozen=True, slots=True)
class MapSource:
    """One ``--map`` of ``lanenav synth``: the loaded map and its sampled stretches
    (``wanted`` were asked for; fewer when the map has fewer usable poses)."""

    path: str
    hdmap: Any
    stretches: list[RoadStretch]
    wanted: int


def map_sources(paths: Sequence[str], count: int, seed: int) -> list[MapSource]:
    """Load each map and sample enough stretches for its share of ``count`` frames.
    Raises :class:`DatagenError` naming the file when a map does not load or has no
    carriageway with a well-defined lane count."""
    per_map = -(-count // len(paths))
    out = []
    for k, path in enumerate(paths):
        try:
            hdmap = load_map(path)
        except Exception as e:  # the loaders' errors name the file and the problem
            raise DatagenError(str(e)) from e
        rng = np.random.default_rng([seed, k])
        got = sample_stretches(hdmap, per_map, rng, name=map_name(path))
        if not got:
            raise DatagenError(f"{path}: no carriageway with a well-defined lane count found")
        out.append(MapSource(path, hdmap, got, per_map))
    return out


def frame_maker(
    split: str,
    part: str,
    seed: int,
    size: tuple[int, int] | None,
    *,
    look: str | None,
    dense: bool,
    maps: Sequence[MapSource] = (),
) -> Callable[[int], Frame]:
    """``frame(i)`` of the split: the generator's own road, or with ``maps`` the stretches
    of the maps in turn (labels then gain ``map``, ``map_lane_id``, ``lat_deg``,
    ``lon_deg``, ``heading_deg``)."""

    def frame(i: int) -> Frame:
        """(image, labels dict, projected lines, lane map or None) of frame ``i``."""
        if not maps:
            img, lab, lines = render_frame(
                split,
                part,
                seed,
                i,
                size,
                with_lines=True,
                look=look,
                dense=dense,
            )
            return img, lab.to_dict(), lines, lab.lane_map
        src = maps[i % len(maps)]
        path, hdmap, stretches = src.path, src.hdmap, src.stretches
        st = stretches[(i // len(maps)) % len(stretches)]
        rng = frame_rng(f"map|{split}|{look}", part, seed, i)
        setup = sample_map_setup(st, split, rng, size, look=look)
        img, lab, lines = render_setup(setup, rng, size, with_lines=True, dense=dense)
        cam = camera_of(setup)
        lat, lon = hdmap.to_wgs84(float(cam.position_m[0]), float(cam.position_m[1]))
        d = lab.to_dict()
        d.update(
            map=st.map_name or Path(path).name,
            map_lane_id=st.lane_id,
            lat_deg=lat,
            lon_deg=lon,
            heading_deg=float(
                (setup.road.heading_deg(0.0) + setup.vehicle_yaw_deg + setup.mount_yaw_deg) % 360.0
            ),
        )
        return img, d, lines, lab.lane_map

    return frame


def write_frames(
    out: str | os.PathLike,
    count: int,
    frame: Callable[[int], Frame],
    *,
    split: str,
    part: str,
    seed: int,
    look: str | None,
    quality: int = 92,
    preview: str | os.PathLike | None = None,
) -> list[Visibility]:
    """Write frames ``0..count-1`` of ``frame`` and ``labels.jsonl`` into ``out`` (and a
    contact sheet of the first 16 to ``preview``). Returns the frames'
    :class:`~model.synth.visibility.Visibility` (frames with a dense lane map only).
    Raises :class:`DatagenError` when ``out`` or ``preview`` cannot be written; nothing
    half-written is left in ``out``."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        raise DatagenError(f"cannot write to {out}: {e.strerror or e}") from e
    try:
        tiles = []
        lines_out = []
        vis = []
        for i in range(count):
            img, labels, lines, lane_map = frame(i)
            stem = f"{split}_{part}_{seed}_{i:06d}"
            name = f"{stem}.jpg"
            if not cv2.imwrite(str(tmp / name), img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
                raise OSError(f"could not write {name}")
            if lane_map is not None and not cv2.imwrite(str(tmp / f"{stem}.lanes.png"), lane_map):
                raise OSError(f"could not write {stem}.lanes.png")
            d = {
                "file": name,
                "split": split,
                "part": part,
                "seed": seed,
                "index": i,
                "look": look or "mixed",
            }
            d.update(labels)
            if lane_map is not None:
                v = frame_visibility(img, lane_map)
                vis.append(v)
                d.update(
                    paint_contrast=round(v.paint_contrast, 1)
                    if math.isfinite(v.paint_contrast)
                    else None,
                    road_luma=round(v.road_luma, 1) if math.isfinite(v.road_luma) else None,
                )
            lines_out.append(json.dumps(d))
            if preview and len(tiles) < 16:
                # every other tile shows the dense lane map over the frame
                dense_tile = lane_map is not None and len(tiles) % 2 == 1
                shown = overlay_lanes(img, lane_map) if dense_tile else img
                tiles.append(annotate(shown, d, lines))
        # labels.jsonl last: a folder with it is complete
        (tmp / "labels.jsonl.part").write_text("\n".join(lines_out) + "\n")
        os.replace(tmp / "labels.jsonl.part", tmp / "labels.jsonl")
        if out.exists():
            for p in tmp.iterdir():
                os.replace(p, out / p.name)
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise DatagenError(f"cannot write to {out}: {e.strerror or e}") from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if preview and not cv2.imwrite(
        str(preview),
        contact_sheet(tiles, cols=4, tile_w=256),
        [cv2.IMWRITE_PNG_COMPRESSION, 9],
    ):
        raise DatagenError(f"could not write preview {preview}")
    return vis
