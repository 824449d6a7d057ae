"""The stretch bank: stretches over many maps, built once per seed, kept in one
pickle-free ``.npz``.

:func:`build_stretch_bank` samples each map with its own seed; :func:`save_bank` and
:func:`load_bank` write and read it exactly; :func:`cached_bank` rebuilds it only when the
maps (by content) or the arguments changed.
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
import zlib
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from mapmatch import MapMatchError, load_map
from model.synth.scene import RoadStretch
from service.datagen.maps import eval_maps, file_sha256, map_name, training_maps
from service.datagen.stretches import sample_stretches

log = logging.getLogger(__name__)


def build_stretch_bank(
    paths: Iterable[str | os.PathLike],
    per_map: int,
    seed: int,
    *,
    ahead_m: float = 150.0,
    behind_m: float = 10.0,
    timings: dict[str, float] | None = None,
) -> list[RoadStretch]:
    """Up to ``per_map`` stretches from each map in ``paths``, in the order given.

    Each map draws from its own generator seeded by ``(seed, crc32(map name))``, so a
    map's stretches do not change when maps are added or removed. Maps that fail to load
    or give no stretch are skipped with a warning. Passing a reserved evaluation map is
    allowed (evaluation banks) but logged. ``timings``, if given, receives the seconds
    spent loading maps (``load_s``) and sampling them (``sample_s``)."""
    out: list[RoadStretch] = []
    t0 = time.perf_counter()
    load_s = 0.0
    reserved = {p.resolve() for p in eval_maps()}
    for p in paths:
        p = Path(p)
        name = map_name(p)
        if p.resolve() in reserved:
            log.info("%s is a reserved evaluation map: use this bank for evaluation only", name)
        t = time.perf_counter()
        try:
            hdmap = load_map(p)
        except (MapMatchError, OSError, ValueError) as e:  # one bad map must not stop it
            log.warning("skipping map %s: %s", name, e)
            continue
        finally:
            load_s += time.perf_counter() - t
        rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
        got = sample_stretches(hdmap, per_map, rng, ahead_m=ahead_m, behind_m=behind_m, name=name)
        if not got:
            log.warning("skipping map %s: no usable carriageway", name)
        out.extend(got)
    total_s = time.perf_counter() - t0
    log.info(
        "stretch bank: %d stretches in %.1f s (%.1f s loading maps)", len(out), total_s, load_s
    )
    if timings is not None:
        timings.update(load_s=load_s, sample_s=total_s - load_s)
    return out


BANK_FORMAT = 1


def _pack_lines(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Polylines -> (points (P, 3), offsets (L + 1,), dims (L,)); 2-D lines get z = 0."""
    dims = np.array([np.asarray(b).shape[1] for b in lines], dtype=np.int8)
    pts = [
        np.pad(np.asarray(b, np.float64), ((0, 0), (0, 3 - np.asarray(b).shape[1]))) for b in lines
    ]
    lens = np.array([len(b) for b in lines], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    return points, offsets, dims


def save_bank(path: str | os.PathLike, stretches: Sequence[RoadStretch], key: str = "") -> None:
    """Write stretches to one ``.npz`` of plain arrays (no pickle; :func:`load_bank`
    reads it back exactly). ``key`` is stored for :func:`cached_bank`."""
    lines: list[np.ndarray] = []
    marks: list[str] = []
    n_b, n_o = [], []
    for st in stretches:
        if len(st.markings) != len(st.boundaries_m) or len(st.other_markings) != len(
            st.other_boundaries_m
        ):
            raise ValueError("a stretch needs one marking per boundary")
        lines += [*st.boundaries_m, *st.other_boundaries_m]
        marks += [*st.markings, *st.other_markings]
        n_b.append(len(st.boundaries_m))
        n_o.append(len(st.other_boundaries_m))
    points, offsets, dims = _pack_lines(lines)
    s = list(stretches)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        format=np.int64(BANK_FORMAT),
        key=np.array(key),
        points=points,
        offsets=offsets,
        dims=dims,
        line_markings=np.array(marks, dtype=str),
        n_boundaries=np.array(n_b, dtype=np.int64),
        n_other=np.array(n_o, dtype=np.int64),
        position_m=np.array([st.position_m for st in s], dtype=np.float64).reshape(-1, 2),
        heading_deg=np.array([st.heading_deg for st in s], dtype=np.float64),
        ego_lane=np.array([st.ego_lane for st in s], dtype=np.int64),
        lane_count=np.array([st.lane_count for st in s], dtype=np.int64),
        lane_id=np.array([st.lane_id for st in s], dtype=str),
        lat_deg=np.array([st.lat_deg for st in s], dtype=np.float64),
        lon_deg=np.array([st.lon_deg for st in s], dtype=np.float64),
        map_name=np.array([st.map_name for st in s], dtype=str),
    )
    os.replace(tmp, path)  # a reader never sees half a bank


def _read(path: str | os.PathLike) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if int(data["format"]) != BANK_FORMAT:
        raise ValueError(
            f"{path}: stretch bank format {int(data['format'])}, expected {BANK_FORMAT}"
        )
    return data


def load_bank(path: str | os.PathLike) -> list[RoadStretch]:
    """Stretches written by :func:`save_bank`, in the same order, equal array for array."""
    z = _read(path)
    pts, off, dims, marks = z["points"], z["offsets"], z["dims"], z["line_markings"]
    lines = [pts[off[i] : off[i + 1], : int(dims[i])].copy() for i in range(len(dims))]
    out, j = [], 0
    for i in range(len(z["heading_deg"])):
        nb, no = int(z["n_boundaries"][i]), int(z["n_other"][i])
        out.append(
            RoadStretch(
                boundaries_m=tuple(lines[j : j + nb]),
                markings=tuple(str(m) for m in marks[j : j + nb]),
                position_m=z["position_m"][i].copy(),
                heading_deg=float(z["heading_deg"][i]),
                ego_lane=int(z["ego_lane"][i]),
                lane_count=int(z["lane_count"][i]),
                lane_id=str(z["lane_id"][i]),
                lat_deg=float(z["lat_deg"][i]),
                lon_deg=float(z["lon_deg"][i]),
                map_name=str(z["map_name"][i]),
                other_boundaries_m=tuple(lines[j + nb : j + nb + no]),
                other_markings=tuple(str(m) for m in marks[j + nb : j + nb + no]),
            )
        )
        j += nb + no
    return out


def bank_key(paths: Iterable[str | os.PathLike], per_map: int, seed: int, **kw: float) -> str:
    """What a bank depends on: format, arguments, and each map's name and content."""
    h = hashlib.sha256(f"{BANK_FORMAT}|{per_map}|{seed}|{sorted(kw.items())}".encode())
    for p in paths:
        h.update(f"|{map_name(p)}:{file_sha256(Path(p))}".encode())
    return h.hexdigest()


def cached_bank(
    path: str | os.PathLike,
    paths: Sequence[str | os.PathLike] | None = None,
    per_map: int = 60,
    seed: int = 0,
) -> list[RoadStretch]:
    """The bank at ``path`` if it was built from the same maps (by content), ``per_map``
    and ``seed``; else build it (default maps: :func:`training_maps`) and save it there.
    The sampling code itself is not in the key: delete the file after changing it."""
    paths = list(training_maps() if paths is None else paths)
    key = bank_key(paths, per_map, seed)
    p = Path(path)
    if p.is_file():
        try:
            if str(_read(p)["key"]) == key:
                return load_bank(p)
            log.info("%s was built from other maps or arguments; rebuilding", p)
        except (OSError, ValueError, KeyError) as e:
            log.warning("%s unreadable (%s); rebuilding", p, e)
    bank = build_stretch_bank(paths, per_map, seed)
    save_bank(p, bank, key=key)
    return bank
