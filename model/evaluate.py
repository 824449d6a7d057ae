"""Evaluation of EgoLaneNet on the synthetic splits: the paper's Table I and figures.

The report holds, per split: F1 at the chosen threshold and with no rejection (threshold
1, where F1 equals accuracy), accuracy of the absolute lane (lane from the left, the lane
count being known) with the paper's single-head decision and with the fused two-head
decision side by side, per-head confusion matrices, the uncertainty-precision curve
(paper Fig. 6), and, for the first split, uncertainty against occlusion ratio (Fig. 8)
and probabilities and uncertainty along a rendered lane change (Fig. 7).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from model.evidential import dirichlet
from model.fusion import fuse_heads
from model.metrics import (
    confusion_matrix,
    decisions,
    f1_score,
    lane_from_left,
    uncertainty_precision_curve,
)
from model.network import EgoLaneNet

log = logging.getLogger(__name__)

OCCLUSION_RATIOS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


@dataclass(frozen=True, slots=True)
class Outputs:
    """Network outputs on a set of frames, as numpy arrays."""

    probs: np.ndarray  # (N, 2, M)
    uncertainty: np.ndarray  # (N, 2)
    vp: np.ndarray  # (N, 2) normalised input coords
    horizon: np.ndarray  # (N, 2) unit normal


@torch.no_grad()
def run_network(net: EgoLaneNet, images: np.ndarray, batch_size: int = 64) -> Outputs:
    """Run ``net`` on uint8 RGB images ``(N, 3, H, W)`` at its input size."""
    net.eval()
    probs, unc, vps, hzs = [], [], [], []
    for i in range(0, len(images), batch_size):
        x = torch.from_numpy(np.ascontiguousarray(images[i : i + batch_size])).float() / 255.0
        out = net(x)
        _, p, u = dirichlet(out.evidence)
        probs.append(p.numpy())
        unc.append(u.numpy())
        vps.append(out.vp.numpy())
        hzs.append(out.horizon.numpy())
    return Outputs(
        probs=np.concatenate(probs).astype(np.float64),
        uncertainty=np.concatenate(unc).astype(np.float64),
        vp=np.concatenate(vps),
        horizon=np.concatenate(hzs),
    )


def fused_lanes(outputs: Outputs, lane_count: np.ndarray) -> np.ndarray:
    """Argmax of the fused two-head distribution over the known lane count, per sample."""
    out = np.empty(len(lane_count), dtype=np.int64)
    for i, n in enumerate(lane_count):
        if n < 1:
            out[i] = -1
            continue
        dist = fuse_heads(
            outputs.probs[i, 0],
            outputs.probs[i, 1],
            outputs.uncertainty[i, 0],
            outputs.uncertainty[i, 1],
            int(n),
        )
        out[i] = int(np.argmax(dist))
    return out


def split_report(
    outputs: Outputs, frames: dict[str, np.ndarray], threshold: float
) -> dict[str, Any]:
    """All per-split numbers of the report from network outputs and the frames' labels."""
    labels = frames["labels"].astype(np.int64)
    lane_count = frames["lane_count"].astype(np.int64)
    num_classes = outputs.probs.shape[-1]
    head, index, accepted = decisions(outputs.probs, outputs.uncertainty, threshold)
    _, _, all_accepted = decisions(outputs.probs, outputs.uncertainty, 1.0)
    chosen_u = outputs.uncertainty[np.arange(len(head)), head]
    at_threshold = f1_score(head, index, accepted, labels)
    no_rejection = f1_score(head, index, all_accepted, labels)

    known = (labels[:, 0] >= 0) & (lane_count >= 1)
    true_lane = labels[:, 0]
    paper_lane = lane_from_left(head, index, lane_count)
    fused_lane = fused_lanes(outputs, lane_count)
    abs_paper = (
        float(np.mean(paper_lane[known] == true_lane[known])) if known.any() else float("nan")
    )
    abs_fused = (
        float(np.mean(fused_lane[known] == true_lane[known])) if known.any() else float("nan")
    )

    per_head_pred = outputs.probs.argmax(axis=-1)
    confusion = {
        name: confusion_matrix(labels[:, h], per_head_pred[:, h], num_classes).tolist()
        for h, name in enumerate(("left", "right"))
    }
    vp_err = None
    if "vp" in frames and "geo_valid" in frames and frames["geo_valid"].any():
        g = frames["geo_valid"].astype(bool)
        vp_err = float(np.mean(np.linalg.norm(outputs.vp[g] - frames["vp"][g], axis=1)))
    return {
        "count": int(len(labels)),
        "threshold": threshold,
        "f1": at_threshold.f1,
        "precision": at_threshold.precision,
        "recall": at_threshold.recall,
        "accepted_share": at_threshold.accepted_share,
        "f1_no_rejection": no_rejection.f1,
        "abs_lane_accuracy_paper": abs_paper,
        "abs_lane_accuracy_fused": abs_fused,
        "head_choice_left_share": float(np.mean(head == 0)),
        "mean_chosen_uncertainty": float(np.mean(chosen_u)),
        "vp_mean_error_normalised": vp_err,
        "confusion": confusion,
        "uncertainty_precision": uncertainty_precision_curve(head, index, chosen_u, labels),
    }


def occlusion_curve(
    net: EgoLaneNet, frames: dict[str, np.ndarray], ratios: tuple[float, ...] = OCCLUSION_RATIOS
) -> dict[str, list[float]]:
    """Mean chosen-head uncertainty and F1 (no rejection) as occlusion masks grow (Fig. 8).

    The masks start at the image edges and grow towards the labelled vanishing point.
    """
    from model.synth.augment import occlusion_mask

    images = frames["image"]
    h, w = images.shape[2:]
    mean_u, f1 = [], []
    for r in ratios:
        masked = images.copy()
        for i in range(len(images)):
            vp_px = ((frames["vp"][i, 0] + 1) / 2 * w, (frames["vp"][i, 1] + 1) / 2 * h)
            m = occlusion_mask((w, h), vp_px, r)
            masked[i][:, m] = 0
        out = run_network(net, masked)
        head, index, acc = decisions(out.probs, out.uncertainty, 1.0)
        mean_u.append(float(np.mean(out.uncertainty[np.arange(len(head)), head])))
        f1.append(f1_score(head, index, acc, frames["labels"]).f1)
    return {"ratio": list(ratios), "mean_uncertainty": mean_u, "f1_no_rejection": f1}


def lane_change_curve(
    net: EgoLaneNet, split: str, seed: int, input_size: tuple[int, int]
) -> dict[str, Any]:
    """Probabilities and uncertainty of both heads along a rendered lane change (Fig. 7)."""
    from model.synth import lane_change_sequence

    seq = lane_change_sequence(split=split, seed=seed, frames=21, size_wh=input_size)
    images = np.ascontiguousarray(seq["images"][..., ::-1].transpose(0, 3, 1, 2))  # BGR->RGB CHW
    out = run_network(net, images)
    return {
        "lateral_m": np.asarray(seq["lateral_m"]).tolist(),
        "line_m": seq["line_m"],
        "labels": [[lab["left"], lab["right"]] for lab in seq["labels"]],
        "probs_left": out.probs[:, 0].tolist(),
        "probs_right": out.probs[:, 1].tolist(),
        "uncertainty_left": out.uncertainty[:, 0].tolist(),
        "uncertainty_right": out.uncertainty[:, 1].tolist(),
    }


def evaluate(
    net: EgoLaneNet,
    splits: list[str],
    count: int,
    seed: int,
    threshold: float,
    input_size: tuple[int, int],
    figures: bool = True,
    part: str = "test",
    *,
    look: str | None = None,
    stretches: list | None = None,
    maps_name: str = "maps",
) -> dict[str, Any]:
    """Render ``count`` test frames per split from ``seed`` and evaluate ``net`` on them.

    Two more columns on request, each of ``count`` frames spread evenly over the cameras
    of ``splits``: ``look:<look>`` (the splits' scenes in one look family, e.g. the one
    held out of training) and ``maps_name`` (frames on the real-map ``stretches``, e.g.
    of the maps reserved for evaluation, in the training looks).
    """
    from model.synth import render_set
    from model.synth.stream import split_stretches

    report: dict[str, Any] = {"seed": seed, "part": part, "count_per_split": count, "splits": {}}
    t0 = time.perf_counter()
    first_frames = None
    columns: list[tuple[str, Any]] = [
        (split, lambda split=split: render_set(split, part, seed, count, input_size))
        for split in splits
    ]
    per = [count // len(splits) + (1 if i < count % len(splits) else 0) for i in range(len(splits))]
    if look is not None:
        columns.append(
            (
                f"look:{look}",
                lambda: _concat(
                    render_set(sp, part, seed, n, input_size, look=look)
                    for sp, n in zip(splits, per, strict=True)
                    if n
                ),
            )
        )
    if stretches:
        columns.append(
            (
                maps_name,
                lambda: _concat(
                    render_set(
                        sp,
                        part,
                        seed + k,
                        n,
                        input_size,
                        stretches=split_stretches(stretches, k, len(splits)),
                    )
                    for k, (sp, n) in enumerate(zip(splits, per, strict=True))
                    if n
                ),
            )
        )
    for split, render_column in columns:
        frames = render_column()
        outputs = run_network(net, frames["image"])
        report["splits"][split] = split_report(outputs, frames, threshold)
        log.info(
            "%s: F1 %.3f (no rejection %.3f)",
            split,
            report["splits"][split]["f1"],
            report["splits"][split]["f1_no_rejection"],
        )
        if first_frames is None:
            first_frames = {k: v[: min(len(v), 128)] for k, v in frames.items()}
    if figures and first_frames is not None:
        report["occlusion"] = occlusion_curve(net, first_frames)
        report["lane_change"] = lane_change_curve(net, splits[0], seed, input_size)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    return report


def _concat(parts) -> dict[str, np.ndarray]:
    parts = list(parts)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def table_one(report: dict[str, Any]) -> str:
    """The paper's Table I layout (splits as columns), as plain text."""
    splits = list(report["splits"])
    rows = [
        ("F1 @thr", "f1"),
        ("F1 no rej.", "f1_no_rejection"),
        ("precision", "precision"),
        ("recall", "recall"),
        ("abs lane (paper)", "abs_lane_accuracy_paper"),
        ("abs lane (fused)", "abs_lane_accuracy_fused"),
    ]
    width = max(12, *(len(s) + 1 for s in splits))
    head = f"{'':18}" + "".join(f"{s:>{width}}" for s in splits)
    lines = [head, "-" * len(head)]
    for label, key in rows:
        vals = []
        for s in splits:
            v = report["splits"][s][key]
            vals.append(
                f"{100 * v:>{width}.1f}" if v is not None and np.isfinite(v) else f"{'-':>{width}}"
            )
        lines.append(f"{label:18}" + "".join(vals))
    return "\n".join(lines)


def plot_report(report: dict[str, Any], out_dir: Path) -> list[Path]:
    """PNG figures of the report: UP curve, occlusion, lane change, confusion matrices."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []

    fig, ax = plt.subplots(figsize=(6, 4))
    for split, r in report["splits"].items():
        c = r["uncertainty_precision"]
        ax.plot(c["threshold"], c["precision"], marker=".", label=split)
    ax.set_xlabel("uncertainty threshold")
    ax.set_ylabel("precision")
    ax.set_title("Uncertainty-precision (paper Fig. 6)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    written.append(out_dir / "uncertainty_precision.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    if "occlusion" in report:
        o = report["occlusion"]
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(
            o["ratio"], o["mean_uncertainty"], marker="o", label="mean uncertainty (chosen head)"
        )
        ax.plot(o["ratio"], o["f1_no_rejection"], marker="s", label="F1, no rejection")
        ax.set_xlabel("occlusion ratio")
        ax.set_ylim(0, 1.05)
        ax.set_title("Uncertainty under occlusion (paper Fig. 8)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        written.append(out_dir / "occlusion.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    if "lane_change" in report:
        lc = report["lane_change"]
        x = np.asarray(lc["lateral_m"])
        fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for ax, head in zip(axes, ("left", "right"), strict=True):
            p = np.asarray(lc[f"probs_{head}"])
            for m in range(p.shape[1]):
                ax.plot(x, p[:, m], label=f"p(class {m})")
            ax.plot(x, lc[f"uncertainty_{head}"], "k--", label="uncertainty")
            ax.set_ylabel(f"{head} head")
            ax.set_ylim(0, 1.05)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        for ax in axes:
            ax.axvline(lc["line_m"], color="grey", lw=0.8)
        axes[-1].set_xlabel("camera position right of the carriageway's left edge (m)")
        axes[0].set_title("Probabilities and uncertainty along a lane change (paper Fig. 7)")
        fig.tight_layout()
        written.append(out_dir / "lane_change.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    splits = list(report["splits"])
    fig, axes = plt.subplots(2, len(splits), figsize=(2.2 * len(splits), 4.6), squeeze=False)
    for j, split in enumerate(splits):
        for i, head in enumerate(("left", "right")):
            m = np.asarray(report["splits"][split]["confusion"][head])
            ax = axes[i, j]
            ax.imshow(m, cmap="Blues")
            for (r, c), v in np.ndenumerate(m):
                ax.text(c, r, str(v), ha="center", va="center", fontsize=6)
            ax.set_xticks(range(m.shape[1]))
            ax.set_yticks(range(m.shape[0]), labels=[*map(str, range(m.shape[1])), ">=M", "?"])
            ax.tick_params(labelsize=6)
            if i == 0:
                ax.set_title(split, fontsize=7)
            if j == 0:
                ax.set_ylabel(f"{head}: true", fontsize=7)
    fig.suptitle("Per-head confusion (rows true, columns predicted)", fontsize=8)
    fig.tight_layout()
    written.append(out_dir / "confusion.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written
