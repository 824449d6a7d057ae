"""Splits, seeding, the streaming dataset, fixed sets, lane-change sequences."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.synth import (
    SPLITS,
    SynthError,
    SynthStream,
    lane_change_sequence,
    render_set,
    sample_frame,
)
from model.synth.dataset import render_frame, sample_setup
from model.synth.splits import frame_rng, frame_seed, get_recipe

W, H = 96, 64


def test_splits__the_eight_of_design():
    assert SPLITS == (
        "mms-urban",
        "mms-suburban",
        "mms-rural",
        "phone-horizontal",
        "phone-vertical",
        "phone-front",
        "phone-pan",
        "phone-tilt",
    )
    with pytest.raises(SynthError):
        get_recipe("gangnam")


def test_seeds__parts_are_disjoint_and_frames_reproducible():
    seeds = {
        (p, i): frame_seed("mms-urban", p, 0, i)
        for p in ("train", "val", "test")
        for i in range(200)
    }
    assert len(set(seeds.values())) == len(seeds)
    a, la = render_frame("phone-tilt", "test", 4, 7, (W, H))
    b, lb = render_frame("phone-tilt", "test", 4, 7, (W, H))
    assert np.array_equal(a, b) and la.to_dict() == lb.to_dict()
    c, _ = render_frame("phone-tilt", "val", 4, 7, (W, H))
    assert not np.array_equal(a, c)


def test_ego_lane__balanced_over_lanes():
    """Ego lane is uniform among the lanes: the left label's share per lane count."""
    counts = {}
    for i in range(120):
        rng = frame_rng("mms-urban", "train", 0, i)
        s = sample_setup("mms-urban", rng, (W, H))
        n = len(s.offsets_m) - 1
        counts.setdefault(n, []).append(s.ego_lane)
    for n, egos in counts.items():
        assert min(egos) >= 0 and max(egos) <= n - 1
    all_rel = [e / max(1, n - 1) for n, es in counts.items() for e in es if n > 1]
    assert 0.4 < float(np.mean(all_rel)) < 0.6


@pytest.mark.parametrize("split", SPLITS)
def test_sample_frame__every_split_renders(split):
    rng = np.random.default_rng(0)
    img, lab = sample_frame(split, rng, (W, H))
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame
    recipe = get_recipe(split)
    assert lab["mount"] == recipe.camera.mount
    assert lab["orientation"] == recipe.camera.orientation
    assert np.isfinite(lab["vp"]).all()


def test_sample_frame__native_size_keeps_orientation():
    img, lab = sample_frame("phone-vertical", np.random.default_rng(1))
    assert img.shape[0] > img.shape[1]
    assert (lab["width"], lab["height"]) == (img.shape[1], img.shape[0])


def test_split_extrinsics__pan_and_tilt_ranges():
    pans = [
        abs(sample_frame("phone-pan", frame_rng("phone-pan", "val", 0, i), (W, H))[1]["yaw_deg"])
        for i in range(6)
    ]
    assert min(pans) > 8.0
    rolls = [
        sample_frame("phone-tilt", frame_rng("phone-tilt", "val", 0, i), (W, H))[1]
        for i in range(6)
    ]
    assert max(abs(r["roll_deg"]) for r in rolls) > 5.0
    heights = [
        sample_frame("mms-urban", frame_rng("mms-urban", "val", 0, i), (W, H))[1]["camera_height_m"]
        for i in range(4)
    ]
    assert all(1.9 < h < 2.5 for h in heights)


def test_render_set__stacked_fields():
    out = render_set("mms-rural", "val", 0, 5, (W, H))
    assert out["image"].shape == (5, 3, H, W) and out["image"].dtype == np.uint8
    assert out["labels"].shape == (5, 2) and out["labels"].dtype == np.int64
    assert out["vp"].shape == (5, 2) and out["vp"].dtype == np.float32
    assert np.allclose(np.linalg.norm(out["horizon"], axis=1), 1.0, atol=1e-5)
    assert out["geo_valid"].dtype == bool and out["lane_count"].shape == (5,)
    known = out["labels"][:, 0] >= 0
    assert np.all(out["lane_count"][known] == out["labels"][known].sum(1) + 1)
    again = render_set("mms-rural", "val", 0, 5, (W, H))
    assert np.array_equal(out["image"], again["image"])
    with pytest.raises(SynthError):
        render_set("mms-rural", "val", 0, 0, (W, H))


def test_stream__yields_interface_tensors_and_mixture():
    ds = SynthStream(
        {"mms-urban": 1.0, "phone-tilt": 1.0},
        "train",
        seed=3,
        input_size=(W, H),
        augment=True,
        length=4,
    )
    items = list(ds)
    assert len(items) == 4
    it = items[0]
    assert it["image"].dtype == torch.uint8 and it["image"].shape == (3, H, W)
    assert it["labels"].dtype == torch.long and it["labels"].shape == (2,)
    assert it["vp"].dtype == torch.float32 and it["horizon"].shape == (2,)
    assert it["geo_valid"].dtype == torch.bool and it["lane_count"].dtype == torch.long
    assert it["occlusion"].dtype == torch.float32
    again = list(
        SynthStream(
            {"mms-urban": 1.0, "phone-tilt": 1.0}, "train", seed=3, input_size=(W, H), length=4
        )
    )
    assert torch.equal(items[2]["image"], again[2]["image"])
    with pytest.raises(SynthError):
        SynthStream({"mms-urban": 0.0}, "train")


def test_stream__workers_render_disjoint_indices():
    ds = SynthStream("mms-urban", "train", seed=1, input_size=(32, 24), augment=False, length=4)
    loader = torch.utils.data.DataLoader(ds, batch_size=None, num_workers=2)
    imgs = [b["image"] for b in loader]
    assert len(imgs) == 4
    direct = [torch.from_numpy(ds.sample(i)["image"]) for i in range(4)]
    for d in direct:
        assert any(torch.equal(d, x) for x in imgs)


def test_lane_change_sequence__crosses_one_line():
    seq = lane_change_sequence("mms-urban", seed=0, frames=7, size_wh=(W, H))
    assert seq["images"].shape == (7, H, W, 3)
    lefts = [lab["left"] for lab in seq["labels"]]
    assert lefts[-1] == lefts[0] + 1
    assert all(b - a in (0, 1) for a, b in zip(lefts, lefts[1:], strict=False))
    lat = seq["lateral_m"]
    assert np.all(np.diff(lat) > 0)
    crossed = [x > seq["line_m"] for x in lat]
    assert [lab["left"] - lefts[0] for lab in seq["labels"]] == [int(c) for c in crossed]


def test_stream__views_per_scene_reuses_scene_and_stays_reproducible():
    ds = SynthStream(
        "phone-horizontal",
        "val",
        seed=2,
        input_size=(W, H),
        augment=False,
        length=6,
        views_per_scene=3,
    )
    items = list(ds)
    assert len(items) == 6
    assert not torch.equal(items[0]["image"], items[1]["image"])  # another camera
    fresh = SynthStream(
        "phone-horizontal", "val", seed=2, input_size=(W, H), augment=False, views_per_scene=3
    )
    assert np.array_equal(fresh.sample(4)["image"], items[4]["image"].numpy())
    with pytest.raises(SynthError):
        SynthStream("mms-urban", "train", views_per_scene=0)
