"""Probe (MODEL.md "Domain check", "Other feature sets"): would other backbone statistics
make a stronger domain check than the pooled T that ``model/domain.py`` measures?

For each feature set: PPCA (16 components) on 64 validation frames per split in the
training looks (stream seed 2); the threshold chosen as ``lanenav fit-domain`` chooses it
(``domain.choose_threshold``: fresh validation frames of the training looks and of the
held-out look, stream seed 3, against one heavy corruption of each), on rendered frames
only. The real photos of ../shared/data/frames are then only *reported* (share flagged);
they take no part in any fit or choice. Taps: the stride-4 and stride-8 maps and the
stride-16 stage before the last (ResNet18 ``layer1``-``layer3``; EfficientNet-Lite0 the
last blocks of its stages 2, 3 and 5), per-channel mean and standard deviation over the
map (signed square root), beside the pooled T of the shipped check (square root).

    python configs/domain_features_probe.py WEIGHTS OUT.json
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from model import domain
from model.checkpoint import load_checkpoint
from model.preprocess import prepare, to_input_array
from model.real_frames import collect_frames
from model.synth import HELD_OUT_LOOK, SPLITS, render_set

COMPONENTS = 16
VARIANTS = {
    "pooled T (the shipped check)": ["pooledT"],
    "pooled T + std of T": ["pooledT", "s16a_std"],
    "stride 4 mean + std": ["s4_mean", "s4_std"],
    "stride 8 mean + std": ["s8_mean", "s8_std"],
    "stride 16 (stage before last) mean + std": ["s16a_mean", "s16a_std"],
    "stride 4 + 8 mean + std": ["s4_mean", "s4_std", "s8_mean", "s8_std"],
    "all of the above": [
        "pooledT",
        "s4_mean",
        "s4_std",
        "s8_mean",
        "s8_std",
        "s16a_mean",
        "s16a_std",
    ],
}


def taps_of(backbone):
    if hasattr(backbone, "layer2"):
        return {"s4": backbone.layer1, "s8": backbone.layer2, "s16a": backbone.layer3}
    from model.efficientnet import STRIDE4_BLOCK

    last = {s: i for i, s in enumerate(backbone.stage_of_block)}
    blocks = backbone._blocks
    return {"s4": blocks[STRIDE4_BLOCK], "s8": blocks[last[2]], "s16a": blocks[last[4]]}


def features(net, store, images_rgb_u8):
    out = {}
    with torch.inference_mode():
        for i in range(0, len(images_rgb_u8), 64):
            x = torch.from_numpy(np.ascontiguousarray(images_rgb_u8[i : i + 64])).float() / 255.0
            d = {"pooledT": net(x).features}
            for k, v in store.items():
                d[k + "_mean"] = v.mean(dim=(2, 3))
                d[k + "_std"] = v.std(dim=(2, 3))
            for k, v in d.items():
                out.setdefault(k, []).append(v.double().numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def vector(feats, keys):
    parts = []
    for k in keys:
        f = feats[k]
        # pooled T is post-ReLU (>= 0, as domain._transform); the taps may be signed
        parts.append(
            np.sqrt(np.maximum(f, 0.0)) if k == "pooledT" else np.sign(f) * np.sqrt(np.abs(f))
        )
    return np.concatenate(parts, axis=1)


def ppca_scorer(x_fit, k):
    """domain.fit's PPCA on already transformed vectors; returns score(x)."""
    mu = x_fit.mean(axis=0)
    _, s, vt = np.linalg.svd(x_fit - mu, full_matrices=False)
    n, c = x_fit.shape
    eig = s**2 / (n - 1)
    floor = 1e-6 * eig[0]
    sigma2 = max(eig[k:].sum() / (c - k), floor)
    w, lam = vt[:k], np.maximum(eig[:k], floor)

    def score(x):
        d = x - mu
        z = d @ w.T
        r = d - z @ w
        return np.sqrt(((z**2 / lam).sum(axis=1) + (r**2).sum(axis=1) / sigma2) / c)

    return score


def main(weights, out_path):
    torch.set_num_threads(1)
    net, cfg, _ = load_checkpoint(weights)
    net.eval()
    store = {}
    for k, m in taps_of(net.backbone).items():
        m.register_forward_hook(lambda _m, _i, o, k=k: store.__setitem__(k, o))
    size = (cfg.input_width, cfg.input_height)

    def frames(look, seed, n):
        return np.concatenate(
            [render_set(sp, "val", seed, n, size, look=look)["image"] for sp in SPLITS]
        )

    fit_frames = frames(None, 2, 64)
    train_ref, held_ref = frames(None, 3, 32), frames(HELD_OUT_LOOK, 3, 32)
    corrupted, kinds = domain.corrupt_set(np.concatenate([train_ref, held_ref]), 2)
    real = []
    for path, _ in collect_frames(Path("../shared/data/frames")):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is not None:
            real.append(prepare(img, cfg)[0])
    sets = {"fit": fit_frames, "train": train_ref, "held": held_ref, "corrupted": corrupted}
    feats = {name: features(net, store, a) for name, a in sets.items()}
    feats["real"] = features(net, store, to_input_array(real).astype(np.float64) * 255.0)
    rows = []
    for name, keys in VARIANTS.items():
        score = ppca_scorer(vector(feats["fit"], keys), COMPONENTS)
        sc = {s: score(vector(f, keys)) for s, f in feats.items()}
        thr, choice = domain.choose_threshold(
            np.concatenate([sc["train"], sc["held"]]), sc["corrupted"]
        )
        row = {
            "features": name,
            "dim": int(vector(feats["fit"], keys).shape[1]),
            "threshold": thr,
            "corrupted_flagged": choice["corrupted_flagged"],
            "train_looks_flagged": float(np.mean(sc["train"] > thr)),
            "held_out_look_flagged": float(np.mean(sc["held"] > thr)),
            "real_flagged": float(np.mean(sc["real"] > thr)),
            "real_frames": len(real),
            "corrupted_flagged_by_kind": {
                k: float(np.mean(sc["corrupted"][kinds == k] > thr)) for k in domain.CORRUPTIONS
            },
        }
        rows.append(row)
        print(
            f"{name:42s} dim {row['dim']:4d}  corruptions flagged {100 * row['corrupted_flagged']:5.1f} %  "
            f"training looks {100 * row['train_looks_flagged']:4.1f} %  held-out look "
            f"{100 * row['held_out_look_flagged']:4.1f} %  | real photos {100 * row['real_flagged']:5.1f} %"
        )
    Path(out_path).write_text(json.dumps({"weights": str(weights), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
