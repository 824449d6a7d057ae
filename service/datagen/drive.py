"""A simulated drive on an HD map with known true lanes: the end-to-end yardstick.

A vehicle drives along the map's lane centerlines (lane keeping, lane changes where the
map allows them, successor lanes at junctions), each frame is rendered by the synthetic
renderer (:mod:`model.synth`) from the map's real lane geometry around the camera (the
carriageway's boundaries and their marking types), and the GNSS the phone would have
logged is the true position plus a lateral bias, a Gauss-Markov random walk and white
noise, with occasional dropouts (rows missing from ``track.csv`` and ``truth.csv``
alike; frames and video keep every frame).

Everything is in the map's local metric frame (x east, y north, metres); WGS84 only in
the written files. All randomness comes from one seed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mapmatch import GnssFix
from mapmatch.carriageway import LaneCache, carriageway_polylines
from mapmatch.types import RADIUS68_PER_SIGMA
from model.synth.camera import Camera
from model.synth.generator import SceneRecipe, make_map_scene
from model.synth.look import check_look, sample_look
from model.synth.mounts import NOMINAL_MOUNTS, MountSpec, nominal_cockpit
from model.synth.photometric import Photometric
from model.synth.render import RenderOptions, render
from model.synth.scene import RoadStretch, SynthError, scene_from_polylines
from service.datagen.errors import DatagenError
from service.drive_files import TrackRow, TruthRow, write_drive

log = logging.getLogger(__name__)

T0_S = 1_714_564_800.0  # 2024-05-01T12:00:00Z: the drives' clock starts here


@dataclass(frozen=True, slots=True)
class GnssErrorModel:
    """GNSS error of a phone, metres and seconds.

    ``lateral_bias_sigma_m``: a constant offset across the travel direction drawn once
    per drive (multipath from one side, antenna placement); ``walk_sigma_m`` and
    ``walk_tau_s``: stationary std and correlation time of a first-order Gauss-Markov
    error per axis; ``white_sigma_m``: independent noise per fix and axis;
    ``heading_sigma_deg``: independent noise of the reported heading per fix;
    ``dropout_rate_hz`` and ``dropout_mean_s``: onsets per second and mean length of
    stretches without fixes. Figures are typical of open-sky phone GNSS (1-sigma of a
    few metres).
    """

    lateral_bias_sigma_m: float = 1.5
    walk_sigma_m: float = 1.5
    walk_tau_s: float = 20.0
    white_sigma_m: float = 0.7
    heading_sigma_deg: float = 3.0
    dropout_rate_hz: float = 0.02
    dropout_mean_s: float = 1.5


@dataclass(frozen=True, slots=True)
class TruePose:
    """Vehicle state at one frame: position (local metres), heading (deg from north),
    the lane it drives in (``lane_id``) and, during a change, the target lane."""

    t_s: float
    x_m: float
    y_m: float
    heading_deg: float
    lane_id: str


class DriveSimulator:
    """Plans a drive on ``hdmap`` and renders it (see the module docstring)."""

    def __init__(
        self,
        hdmap: Any,
        rng: np.random.Generator,
        *,
        speed_mps: float = 12.0,
        lane_change_every_s: float = 12.0,
        lane_change_s: float = 4.0,
    ) -> None:
        self.hdmap = hdmap
        self.rng = rng
        self.speed = speed_mps
        self.change_rate = 1.0 / lane_change_every_s
        self.change_s = lane_change_s
        self.lanes = LaneCache(hdmap)
        self._line = self.lanes.centerline

    def _start_lane(self) -> str:
        ids = list(self.hdmap.lane_ids)
        # prefer lanes with a neighbour (lane changes possible) and room to drive
        good = [
            i for i in ids
            if self._line(i).length > 20.0
            and (self.hdmap.lane_info(i).left_ids or self.hdmap.lane_info(i).right_ids)
        ]  # fmt: skip
        pool = good or ids
        return pool[int(self.rng.integers(0, len(pool)))]

    def _next_lane(self, lane_id: str) -> str | None:
        succ = list(self.hdmap.lane_info(lane_id).successors)
        return succ[int(self.rng.integers(0, len(succ)))] if succ else None

    def plan(self, seconds: float, hz: float) -> list[TruePose]:
        """Poses at ``hz`` for ``seconds``; stops early where the lane graph ends."""
        dt = 1.0 / hz
        lane = self._start_lane()
        s = float(self.rng.uniform(0.0, 0.3)) * self._line(lane).length
        change: tuple[str, float, float] | None = None  # (target lane, target s, progress)
        poses: list[TruePose] = []
        for k in range(int(round(seconds * hz))):
            p, h = self._line(lane).at(s)
            label = lane
            if change is not None:
                tgt, ts, w = change
                q, _h2 = self._line(tgt).at(ts)
                ws = 0.5 - 0.5 * math.cos(math.pi * w)  # smooth lateral profile
                p = (1 - ws) * p + ws * q
                label = tgt if w >= 0.5 else lane
            poses.append(TruePose(T0_S + k * dt, float(p[0]), float(p[1]), h, label))
            # advance
            s += self.speed * dt
            if change is not None:
                tgt, ts, w = change
                ts += self.speed * dt
                w += dt / self.change_s
                change = (tgt, ts, w)
                if w >= 1.0 or ts >= self._line(tgt).length or s >= self._line(lane).length:
                    lane, s, change = tgt, ts, None
            elif self.rng.random() < self.change_rate * dt:
                info = self.hdmap.lane_info(lane)
                sides = []
                if info.can_change_left and info.left_ids:
                    sides.append(info.left_ids[0])
                if info.can_change_right and info.right_ids:
                    sides.append(info.right_ids[0])
                if sides and s + self.speed * self.change_s < self._line(lane).length:
                    tgt = sides[int(self.rng.integers(0, len(sides)))]
                    change = (tgt, self._line(tgt).project(self._line(lane).at(s)[0]), 0.0)
            while s >= self._line(lane).length:
                nxt = self._next_lane(lane)
                if nxt is None:
                    log.info("lane graph ends after %.1f s of driving", k * dt)
                    return poses
                s -= self._line(lane).length
                lane = nxt
        return poses

    # ------------------------------------------------------------------ rendering
    def scene_at(
        self,
        pose: TruePose,
        match: Any,
        ahead_m: float = 150.0,
        behind_m: float = 5.0,
        *,
        look: Any = None,
        rng: np.random.Generator | None = None,
    ):
        """A synthetic :class:`~model.synth.scene.Scene` of the carriageway at ``pose``:
        each lane of ``match`` followed along the lane graph (see
        :func:`mapmatch.carriageway.carriageway_polylines`).

        With a ``look`` (:class:`model.synth.look.Look`) the carriageway is painted and
        dressed in it by :func:`model.synth.generator.make_map_scene` (roadside,
        surroundings and traffic drawn from ``rng``); without one, the plain scene of the
        polylines (grey road, the map's markings as they are)."""
        ids = [lane.id for lane in match.lanes]
        bounds, marks = carriageway_polylines(
            self.hdmap,
            ids,
            np.array([pose.x_m, pose.y_m]),
            ahead_m=ahead_m,
            behind_m=behind_m,
            lanes=self.lanes,
        )
        if look is None:
            return scene_from_polylines(bounds, marks)
        ego = ids.index(pose.lane_id) if pose.lane_id in ids else 0
        stretch = RoadStretch(
            boundaries_m=tuple(bounds),
            markings=tuple(marks),
            position_m=np.array([pose.x_m, pose.y_m]),
            heading_deg=pose.heading_deg,
            ego_lane=ego,
            lane_count=len(ids),
            lane_id=pose.lane_id,
        )
        return make_map_scene(rng or self.rng, SceneRecipe(), look, stretch).scene


def gnss_errors(
    poses: list[TruePose], model: GnssErrorModel, hz: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dx_m, dy_m, keep)``: error of each fix in the local frame and whether the fix
    exists (False in a dropout). The first two seconds never drop out."""
    n = len(poses)
    dt = 1.0 / hz
    bias = rng.normal(0.0, model.lateral_bias_sigma_m)
    h = np.radians([p.heading_deg for p in poses])
    # left normal of heading h in (east, north): (-cos h, sin h)
    dx = bias * -np.cos(h)
    dy = bias * np.sin(h)
    a = math.exp(-dt / model.walk_tau_s)
    walk = rng.normal(0.0, model.walk_sigma_m, 2)
    for k in range(n):
        if k:
            walk = a * walk + rng.normal(0.0, model.walk_sigma_m * math.sqrt(1 - a * a), 2)
        dx[k] += walk[0]
        dy[k] += walk[1]
    dx += rng.normal(0.0, model.white_sigma_m, n)
    dy += rng.normal(0.0, model.white_sigma_m, n)
    keep = np.ones(n, bool)
    k = int(2 * hz)
    while k < n:
        if rng.random() < model.dropout_rate_hz * dt:
            length = max(1, int(round(rng.exponential(model.dropout_mean_s) * hz)))
            keep[k : k + length] = False
            k += length
        k += 1
    return dx, dy, keep


def simulate_drive(
    hdmap: Any,
    out_dir: str | Path,
    *,
    seconds: float = 30.0,
    hz: float = 5.0,
    seed: int = 0,
    mount: str = "roof",
    size_wh: tuple[int, int] = (384, 256),
    gnss: GnssErrorModel | None = None,
    speed_mps: float = 12.0,
    video: bool = True,
    look: str | None = None,
) -> dict[str, Any]:
    """Plan, render and write a drive into ``out_dir`` (``frames/``, ``track.csv``,
    ``truth.csv``, ``drive.mp4``). Returns a small summary dict.

    ``look``: a family of :data:`model.synth.look.LOOK_FAMILIES` (e.g. the held-out
    ``plain``); one look is drawn for the whole drive (surfaces, paint, lighting, sensor)
    and every frame's scene is dressed in it. None: the renderer's default grey look.
    The look and the frames' appearance come from their own generator, so the route, the
    truth and the GNSS position errors of a seed are the same with and without a look."""
    if mount not in NOMINAL_MOUNTS:
        raise DatagenError(f"unknown mount {mount!r}; expected one of {', '.join(NOMINAL_MOUNTS)}")
    if seconds <= 0 or hz <= 0:
        raise DatagenError("--seconds and --hz must be > 0")
    if look is not None:
        try:
            check_look(look)
        except SynthError as e:
            raise DatagenError(str(e)) from None
    rng = np.random.default_rng(seed)
    sim = DriveSimulator(hdmap, rng, speed_mps=speed_mps)
    poses = _plan(sim, seconds, hz)
    out = Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    gnss = gnss or GnssErrorModel()
    dx, dy, keep = gnss_errors(poses, gnss, hz, rng)
    camera = _DriveCamera.of(mount, size_wh, look, seed)
    writer = None
    if video:
        writer = cv2.VideoWriter(
            str(out / "drive.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), hz, size_wh
        )
        if not writer.isOpened():
            raise DatagenError(f"{out / 'drive.mp4'}: cannot open a video writer")
    track: list[TrackRow] = []
    truth: list[TruthRow] = []
    # The track's ``accuracy`` is a 68 % horizontal radius (as phones report it, and as
    # service.drive_files documents the column), not a per-axis sigma: state the radius
    # whose per-axis sigma is the total lateral error (bias, walk and white together).
    lateral_sigma = math.sqrt(
        gnss.lateral_bias_sigma_m**2 + gnss.walk_sigma_m**2 + gnss.white_sigma_m**2
    )
    acc = RADIUS68_PER_SIGMA * lateral_sigma
    unmatched = 0
    for k, pose in enumerate(poses):
        lat, lon = hdmap.to_wgs84(pose.x_m, pose.y_m)
        img, truth_lane = camera.frame(sim, pose, lat, lon, rng, seed)
        if truth_lane is None:
            unmatched += 1
        lane_from_left, count, lane_id = truth_lane or (None, None, None)
        name = f"frames/{k:06d}.jpg"
        cv2.imwrite(str(out / name), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if writer is not None:
            writer.write(img)
        if not keep[k]:
            continue
        glat, glon = hdmap.to_wgs84(pose.x_m + dx[k], pose.y_m + dy[k])
        head = (pose.heading_deg + rng.normal(0.0, gnss.heading_sigma_deg)) % 360.0
        rep_acc = acc * float(rng.uniform(0.8, 1.25))
        track.append(TrackRow(pose.t_s, glat, glon, head, rep_acc, name))
        truth.append(TruthRow(pose.t_s, lat, lon, lane_id, lane_from_left, count))
    if writer is not None:
        writer.release()
    write_drive(out, track, truth)
    return _summary(sim, poses, hz, len(track), keep, unmatched, look)


def _plan(sim: DriveSimulator, seconds: float, hz: float) -> list[TruePose]:
    # lane graphs of real maps end (map edge, dead ends): keep the longest of a few routes
    poses: list[TruePose] = []
    for _attempt in range(8):
        cand = sim.plan(seconds, hz)
        if len(cand) > len(poses):
            poses = cand
        if len(poses) >= int(round(seconds * hz)):
            break
    if len(poses) < 2:
        raise DatagenError(f"{sim.hdmap.name}: could not plan a drive (lane graph too short)")
    return poses


@dataclass(frozen=True, slots=True)
class _DriveCamera:
    """The drive's one camera and how its frames look: the mount, the car body, the
    sensor and, with a look family, one look drawn for the whole drive."""

    mount: str
    spec: MountSpec
    size_wh: tuple[int, int]
    cockpit: Any
    photometric: Photometric
    options: RenderOptions | None
    look: Any  # model.synth.look.Look or None
    look_rng: np.random.Generator | None

    @staticmethod
    def of(mount: str, size_wh: tuple[int, int], family: str | None, seed: int) -> _DriveCamera:
        ph, options, lk, look_rng = Photometric(noise_sigma=2.0, jpeg_quality=0), None, None, None
        if family is not None:
            look_rng = np.random.default_rng([seed, 7_100_001])
            lk = sample_look(family, look_rng, SceneRecipe())
            ph, options = lk.photometric, RenderOptions.from_look(lk)
        spec = NOMINAL_MOUNTS[mount]
        return _DriveCamera(mount, spec, size_wh, nominal_cockpit(mount), ph, options, lk, look_rng)

    def frame(
        self,
        sim: DriveSimulator,
        pose: TruePose,
        lat: float,
        lon: float,
        rng: np.random.Generator,
        seed: int,
    ) -> tuple[np.ndarray, tuple[int | None, int | None, str] | None]:
        """The rendered frame at ``pose`` (at ``lat``, ``lon``) and its truth
        ``(lane_from_left, lane_count, lane_id)``; off the lane graph (a junction gap) a
        grey frame and None."""
        hdmap, spec = sim.hdmap, self.spec
        m = hdmap.match(GnssFix(lat, lon, heading_deg=pose.heading_deg, accuracy_m=0.5))
        if m is None:  # render nothing but keep the time
            return np.full((self.size_wh[1], self.size_wh[0], 3), 90, np.uint8), None
        cam = Camera.from_pose(
            np.array([pose.x_m, pose.y_m, spec.height_m]),
            pose.heading_deg,
            spec.pitch_deg,
            0.0,
            spec.hfov_deg,
            self.size_wh,
        )
        # the same draws for every frame's dressing: the road's colours and the
        # roadside stay those of one drive instead of flickering frame to frame
        dress = None if self.look is None else np.random.default_rng([seed, 7_100_002])
        scene = sim.scene_at(pose, m, look=self.look, rng=dress)
        img, _ = render(
            scene,
            cam,
            self.look_rng or rng,
            self.photometric,
            cockpit=self.cockpit,
            mount=self.mount,
            options=self.options,
        )
        # Truth is the lane the planner drove in, located in the carriageway's
        # left-to-right order; it does not come from the matcher's nearest lane, so a
        # cross-section bug in mapmatch cannot move the truth along with the output.
        ids = [lane.id for lane in m.lanes]
        if pose.lane_id in ids:
            return img, (ids.index(pose.lane_id), m.lane_count, pose.lane_id)
        return img, (None, None, pose.lane_id)  # not in the matched cross-section


def _summary(
    sim: DriveSimulator,
    poses: list[TruePose],
    hz: float,
    fixes: int,
    keep: np.ndarray,
    unmatched: int,
    look: str | None,
) -> dict[str, Any]:
    lanes = [p.lane_id for p in poses]
    return {
        "frames": len(poses),
        "fixes": fixes,
        "dropped": int((~keep).sum()),
        "seconds": len(poses) / hz,
        "lane_changes": sum(
            1
            for a, b in zip(poses, poses[1:], strict=False)
            if a.lane_id != b.lane_id and b.lane_id not in sim.hdmap.lane_info(a.lane_id).successors
        ),
        "lanes_visited": len(set(lanes)),
        "unmatched_truth": unmatched,
        "look": look or "default",
    }
