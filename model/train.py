"""Training loop for EgoLaneNet on streamed synthetic frames (and optional real folders).

The loop is deliberately plain (nanoGPT style): build the network from its config, stream
batches, step Adam under a warm-up + cosine schedule, validate every ``val_every`` steps
on a fixed rendered validation set, keep the best checkpoint by validation F1, and write
everything needed to resume exactly: model, optimiser, scheduler, step and the data seed.

Resuming restarts the data stream from a seed derived from ``(train.seed, step)``; the
stream is a deterministic function of that seed, so a resumed run sees the same frames
as any other run resumed at the same step.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from model.evaluate import run_network, split_report
from model.finetune import freeze_stages, init_backbone, param_groups, set_train_mode
from model.losses import total_loss, w_schedule
from model.network import EgoLaneNet
from model.train_config import RunConfig

log = logging.getLogger(__name__)


def lr_lambda(
    step: int, warmup: int, total: int, min_ratio: float, time_fraction: float = 0.0
) -> float:
    """Linear warm-up to 1, then cosine decay to ``min_ratio`` at ``total`` steps, or
    sooner when ``time_fraction`` (the share of the wall-clock budget spent) runs ahead
    of the steps: a run that a time budget stops still ends annealed, so runs compared
    at equal wall time differ in steps, not in the shape of their schedule."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    progress = min(1.0, max((step - warmup) / max(1, total - warmup), time_fraction))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def data_seed(seed: int, step: int) -> int:
    """Seed of the training stream started at ``step`` (disjoint from val/test seeds by
    the renderer's own partition of seed space by part)."""
    return (seed * 1_000_003 + step) % (2**31 - 1)


def make_stream(run: RunConfig, step: int, stretches=None):
    """The training batches' sample stream (synthetic, real, or a mixture).

    ``stretches``: real-map road stretches (``model.synth.scene.RoadStretch``) for the
    ``train.map_share`` of synthetic frames; ``model`` cannot read maps itself.
    """
    from model.synth import SynthStream

    cfg, tc = run.model, run.train
    size = (cfg.input_width, cfg.input_height)
    from model.aux_dense import DENSE_STRIDE
    from model.synth.augment import AugmentConfig

    aug_cfg = dataclasses.replace(AugmentConfig(), **tc.augment_overrides)
    if tc.map_share > 0 and not stretches:
        raise ValueError("train.map_share > 0 but no map stretches were given")
    synth = SynthStream(
        dict(tc.splits),
        "train",
        data_seed(tc.seed, step),
        size,
        tc.augment,
        augment_config=aug_cfg,
        looks=dict(tc.looks) or None,
        stretches=list(stretches or []) if tc.map_share > 0 else None,
        map_share=tc.map_share,
        dense_stride=DENSE_STRIDE if tc.aux_dense_weight > 0 else None,
    )
    if tc.aux_dense_weight > 0 and tc.real_data:
        raise ValueError("train.aux_dense_weight > 0 needs dense labels: not with real_data")
    if not tc.real_data:
        return synth
    from model.labelled_folder import LabelledFolderStream, MixedStream

    real = LabelledFolderStream(
        list(tc.real_data), size, tc.augment, data_seed(tc.seed, step), augment_config=aug_cfg
    )
    if tc.real_ratio >= 1.0:
        return real
    return MixedStream(synth, real, tc.real_ratio, data_seed(tc.seed, step))


def validation_set(run: RunConfig) -> dict[str, dict[str, np.ndarray]]:
    from model.synth import render_set

    size = (run.model.input_width, run.model.input_height)
    return {
        split: render_set(split, "val", run.train.seed, run.train.val_count, size)
        for split in run.train.validation_splits
    }


def validate(
    net: EgoLaneNet, frames: dict[str, dict[str, np.ndarray]], threshold: float
) -> dict[str, Any]:
    """F1 at the threshold and without rejection, per validation split and in the mean."""
    per_split = {}
    for split, f in frames.items():
        r = split_report(run_network(net, f["image"]), f, threshold)
        per_split[split] = {k: r[k] for k in ("f1", "f1_no_rejection", "abs_lane_accuracy_fused")}
    mean = {
        k: float(np.mean([v[k] for v in per_split.values()])) for k in ("f1", "f1_no_rejection")
    }
    return {"splits": per_split, **mean}


def _targets(batch: dict[str, torch.Tensor], use_vpl: bool) -> dict[str, torch.Tensor]:
    geo = batch["geo_valid"].bool()
    if not use_vpl:
        geo = torch.zeros_like(geo)
    return {
        "labels": batch["labels"].long(),
        "vp": batch["vp"].float(),
        "horizon": batch["horizon"].float(),
        "geo_valid": geo,
    }


def warm_start(net: EgoLaneNet, path: str | Path) -> list[str]:
    """Load the weights of ``path`` into ``net`` where the architecture allows: every
    tensor whose name and shape match (an ablation without attention keeps the backbone
    and heads). Returns the names of ``net``'s tensors left at their initialisation."""
    src, _, _ = load_checkpoint(path)
    theirs = src.state_dict()
    mine = net.state_dict()
    take = {k: v for k, v in theirs.items() if k in mine and mine[k].shape == v.shape}
    if not take:
        raise ValueError(f"train.init_weights {path}: no tensor fits this network")
    net.load_state_dict(take, strict=False)
    fresh = sorted(set(mine) - set(take))
    log.info("warm start from %s (%d tensors; kept fresh: %s)", path, len(take), fresh or "none")
    return fresh


def plot_curves(metrics_path: Path, out_png: Path) -> None:
    """Training curves (loss parts, zero-evidence share, validation F1) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in metrics_path.read_text().splitlines() if line.strip()]
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    if not train:
        return
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    steps = [r["step"] for r in train]
    for key in ("loss", "ml", "kld", "geo"):
        if key in train[0]:
            axes[0].plot(steps, [r[key] for r in train], label=key, lw=1)
    axes[0].set_yscale("log")
    axes[0].set_title("training loss")
    axes[0].legend(fontsize=7)
    axes[1].plot(steps, [r.get("zero_evidence", float("nan")) for r in train], lw=1)
    axes[1].set_ylim(-0.02, 1.02)
    axes[1].set_title("share of heads with zero total evidence")
    if val:
        vs = [r["step"] for r in val]
        axes[2].plot(vs, [r["f1"] for r in val], marker="o", label="val F1 @thr")
        axes[2].plot(
            vs, [r["f1_no_rejection"] for r in val], marker="s", label="val F1 no rejection"
        )
        axes[2].set_ylim(0, 1)
        axes[2].legend(fontsize=7)
    axes[2].set_title("validation")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_png, dpi=100)
    plt.close(fig)


@dataclasses.dataclass(slots=True)
class _Progress:
    """Where a run stands: what a resumable checkpoint stores besides the weights."""

    step: int = 0
    best_f1: float = -1.0
    bad_vals: int = 0
    elapsed_before_s: float = 0.0


@dataclasses.dataclass(slots=True)
class _Parts:
    """The trained modules and their optimiser."""

    net: EgoLaneNet
    aux: Any  # model.aux_dense.DenseAuxHead or None
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    params: list[torch.nn.Parameter]
    frozen: Any  # what freeze_stages froze, for set_train_mode
    memory_format: torch.memory_format


def _build(run: RunConfig, device: str, fresh: bool, budget_spent: Callable[[], float]) -> _Parts:
    """The network (backbone init, warm start and freezing unless resuming: ``fresh``),
    the optional dense heads, Adam over the parameter groups and the LR schedule, which
    anneals on the steps or on ``budget_spent()`` (share of the wall-clock budget),
    whichever runs ahead."""
    tc = run.train
    net = EgoLaneNet(run.model)
    if fresh:
        init_backbone(net, tc.backbone_init)
    if tc.init_weights and fresh:
        warm_start(net, tc.init_weights)
    frozen = freeze_stages(net, tc.freeze_stages)
    memory_format = torch.channels_last if tc.channels_last else torch.contiguous_format
    net = net.to(device, memory_format=memory_format)
    aux = None
    groups = param_groups(net, tc.lr, tc.backbone_lr_scale)
    if tc.aux_dense_weight > 0:
        from model.aux_dense import DenseAuxHead

        aux = DenseAuxHead(net).to(device)
        groups.append({"params": list(aux.parameters()), "lr": tc.lr})
    params = [p for g in groups for p in g["params"]]
    opt = torch.optim.Adam(groups, lr=tc.lr, weight_decay=tc.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda s: lr_lambda(s, tc.warmup_steps, tc.steps, tc.min_lr_ratio, budget_spent()),
    )
    return _Parts(net, aux, opt, sched, params, frozen, memory_format)


def _resume(resume: str | Path, run: RunConfig, parts: _Parts) -> _Progress:
    """Load weights, dense heads, optimiser and schedule of a ``last.pt`` into ``parts``."""
    net_r, cfg_r, _ = load_checkpoint(resume)
    if cfg_r != run.model:
        raise ValueError(f"--resume {resume}: its model config differs from this run's")
    parts.net.load_state_dict(net_r.state_dict())
    state = read_checkpoint(resume).get("extra") or {}
    if "optimizer" not in state:
        raise ValueError(f"--resume {resume}: not a resumable checkpoint (no optimiser state)")
    if parts.aux is not None:
        if "aux_dense" not in state:
            raise ValueError(f"--resume {resume}: it was trained without the dense heads")
        parts.aux.load_state_dict(state["aux_dense"])
    parts.opt.load_state_dict(state["optimizer"])
    parts.sched.load_state_dict(state["scheduler"])
    progress = _Progress(
        int(state["step"]),
        float(state["best_f1"]),
        int(state.get("bad_vals", 0)),
        float(state.get("elapsed_s", 0.0)),
    )
    log.info("resumed from %s at step %d (best F1 %.4f)", resume, progress.step, progress.best_f1)
    return progress


def _checkpoint_meta(run: RunConfig, device: str) -> dict[str, Any]:
    """The metadata every checkpoint of the run carries (name, training data, config)."""
    tc = run.train
    return {
        "name": "egolane-"
        + ("paper" if run.model.base_width == 64 else "lite")
        + ("-effnet" if run.model.backbone == "efficientnet_lite0" else ""),
        "training_data": {
            "synthetic_splits": dict(tc.splits),
            "looks": dict(tc.looks) or "training families, uniform",
            "map_share": tc.map_share,
            "part": "train",
            "real_data": list(tc.real_data),
            "real_ratio": tc.real_ratio,
        },
        "train_config": asdict(tc),
    }


class _Run:
    """One training run's state between steps: checkpoints, validation, the metrics log."""

    def __init__(
        self,
        run: RunConfig,
        out: Path,
        device: str,
        parts: _Parts,
        progress: _Progress,
        val_frames: dict[str, dict[str, np.ndarray]],
    ) -> None:
        self.run, self.out, self.device = run, out, device
        self.parts, self.progress, self.val_frames = parts, progress, val_frames
        self.metrics_path = out / "metrics.jsonl"
        # wall time counts training only (not rendering the validation set), plus what
        # the run being resumed had spent
        self._t_start = time.perf_counter()

    def elapsed(self) -> float:
        return self.progress.elapsed_before_s + time.perf_counter() - self._t_start

    def log_row(self, row: dict[str, Any]) -> None:
        with self.metrics_path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")

    def log_train(self, mean_parts: dict[str, float], w: float) -> dict[str, Any]:
        """Log the loss parts averaged since the last train row; returns the row."""
        row = {
            "kind": "train",
            "step": self.progress.step,
            "lr": self.parts.sched.get_last_lr()[0],
            "w": w,
            **mean_parts,
            "elapsed_s": round(self.elapsed(), 1),
        }
        self.log_row(row)
        return row

    def checkpoint(self, path: Path, metrics: dict[str, Any], resumable: bool) -> None:
        pr, parts = self.progress, self.parts
        meta: dict[str, Any] = {
            **_checkpoint_meta(self.run, self.device),
            "metrics": metrics,
            "step": pr.step,
            "wall_time_s": round(self.elapsed(), 1),
            "device": self.device,
            "threshold": self.run.train.threshold,
        }
        extra = None
        if resumable:
            extra = {
                "optimizer": parts.opt.state_dict(),
                "scheduler": parts.sched.state_dict(),
                "step": pr.step,
                "best_f1": pr.best_f1,
                "bad_vals": pr.bad_vals,
                "elapsed_s": self.elapsed(),
            }
            if parts.aux is not None:
                extra["aux_dense"] = parts.aux.state_dict()
        save_checkpoint(path, parts.net, self.run.model, meta, extra)

    def validation(self) -> dict[str, Any]:
        """Validate, keep ``best.pt`` if it improved, log, write ``last.pt`` and curves."""
        pr, net = self.progress, self.parts.net
        net.eval()
        cpu = self.device != "cpu"
        v = validate(net.cpu() if cpu else net, self.val_frames, self.run.train.threshold)
        net.to(self.device)
        if v["f1"] > pr.best_f1:
            pr.best_f1, pr.bad_vals = v["f1"], 0
            self.checkpoint(self.out / "best.pt", v, resumable=False)
        else:
            pr.bad_vals += 1
        self.log_row(
            {
                "kind": "val",
                "step": pr.step,
                "f1": v["f1"],
                "f1_no_rejection": v["f1_no_rejection"],
                "splits": v["splits"],
                "best_f1": pr.best_f1,
                "elapsed_s": round(self.elapsed(), 1),
            }
        )
        self.checkpoint(self.out / "last.pt", v, resumable=True)
        plot_curves(self.metrics_path, self.out / "curves.png")
        log.info(
            "step %d: val F1 %.4f (no rejection %.4f), best %.4f",
            pr.step,
            v["f1"],
            v["f1_no_rejection"],
            pr.best_f1,
        )
        set_train_mode(net, self.parts.frozen)
        return v

    def step(self, batch: dict[str, torch.Tensor]) -> tuple[dict[str, float], float]:
        """One optimiser step on ``batch``: (loss parts, the loss weight ``w`` used)."""
        run, parts, device = self.run, self.parts, self.device
        tc = run.train
        x = batch["image"].to(device, non_blocking=True).float().div_(255.0)
        x = x.contiguous(memory_format=parts.memory_format)
        targets = {k: v.to(device) for k, v in _targets(batch, run.model.use_vpl).items()}
        out_net = parts.net(x)
        w = w_schedule(self.progress.step, tc.steps)
        loss, loss_parts = total_loss(out_net, targets, w, geometry=run.model.use_vpl)
        if parts.aux is not None:
            from model.aux_dense import dense_loss

            lane_logits, mark_logits = parts.aux()
            d_loss, d_parts = dense_loss(
                lane_logits,
                mark_logits,
                batch["dense_lane"].to(device),
                batch["dense_mark"].to(device),
            )
            loss = loss + tc.aux_dense_weight * d_loss
            loss_parts = {**loss_parts, **d_parts, "loss": float(loss.detach())}
        parts.opt.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(parts.params, tc.grad_clip)
        parts.opt.step()
        parts.sched.step()
        self.progress.step += 1
        return loss_parts, w


def train(
    run: RunConfig,
    out_dir: str | Path,
    resume: str | Path | None = None,
    progress: bool = True,
    device: str | None = None,
    stretches=None,
) -> dict[str, Any]:
    """Train, validate and checkpoint into ``out_dir``; return a summary dict.

    Files: ``last.pt`` (resumable state), ``best.pt`` (best validation F1),
    ``metrics.jsonl`` (one JSON object per log line), ``curves.png``, ``config.json``.
    ``stretches``: map stretches for ``train.map_share`` (see :func:`make_stream`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tc = run.train
    if tc.threads:
        torch.set_num_threads(tc.threads)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(tc.seed)
    clock: list[_Run] = []  # the run's clock once it starts (the schedule reads the budget)

    def budget_spent() -> float:
        return clock[0].elapsed() / tc.max_seconds if clock and tc.max_seconds else 0.0

    parts = _build(run, device, fresh=resume is None, budget_spent=budget_spent)
    state = _Progress() if resume is None else _resume(resume, run, parts)
    (out / "config.json").write_text(json.dumps(run.to_dict(), indent=2, sort_keys=True) + "\n")

    log.info(
        "rendering validation set (%d frames x %d splits)", tc.val_count, len(tc.validation_splits)
    )
    val_frames = validation_set(run)
    loader = DataLoader(
        make_stream(run, state.step, stretches),
        batch_size=tc.batch_size,
        num_workers=tc.workers,
        persistent_workers=tc.workers > 0,
        prefetch_factor=4 if tc.workers > 0 else None,
    )
    r = _Run(run, out, device, parts, state, val_frames)  # its clock starts now
    clock.append(r)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=tc.steps, initial=state.step, unit="step", dynamic_ncols=True)
    set_train_mode(parts.net, parts.frozen)
    acc: dict[str, float] = {}
    n_acc = 0
    stop_reason = "steps"
    data_iter = iter(loader)
    while state.step < tc.steps:
        loss_parts, w = r.step(next(data_iter))
        step = state.step
        # loss_parts["zero_evidence"]: share of (sample, head) pairs whose total evidence
        # is 0, the known failure of ReLU evidence (no gradient reaches a dead head).
        for k, v in loss_parts.items():
            acc[k] = acc.get(k, 0.0) + float(v)
        n_acc += 1
        if bar is not None:
            bar.update(1)
        if step % tc.log_every == 0 or step == tc.steps:
            row = r.log_train({k: v / n_acc for k, v in acc.items()}, w)
            if bar is not None:
                bar.set_postfix(
                    loss=f"{row['loss']:.3f}",
                    f1=f"{max(state.best_f1, 0):.3f}",
                    zero_ev=f"{row['zero_evidence']:.2f}",
                )
            acc, n_acc = {}, 0
        if step % tc.val_every == 0 or step == tc.steps:
            r.validation()
            if tc.early_stopping_patience and state.bad_vals >= tc.early_stopping_patience:
                stop_reason = "early stopping"
                break
        if tc.max_seconds and r.elapsed() >= tc.max_seconds:
            if step % tc.val_every != 0:
                r.validation()
            stop_reason = "time budget"
            break
    if bar is not None:
        bar.close()
    summary = {
        "step": state.step,
        "best_f1": state.best_f1,
        "stop_reason": stop_reason,
        "wall_time_s": round(r.elapsed(), 1),
        "out_dir": str(out),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    log.info(
        "training stopped (%s) at step %d; best val F1 %.4f", stop_reason, state.step, state.best_f1
    )
    return summary
