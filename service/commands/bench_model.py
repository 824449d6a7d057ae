"""``lanenav bench model``: latency, FLOPs and achieved FLOP/s of EgoLaneNet per backend.

Prints, per backend (torch eager, ONNX Runtime CPU), median and p90 ms per frame at
batch 1, FLOPs per frame (``torch.utils.flop_counter.FlopCounterMode``, multiply-add = 2
FLOPs), achieved GFLOP/s, and a reference GFLOP/s of a large float32 matrix product
measured in the same run (the machine's practical ceiling). Optionally (``--train``)
training samples/s of one optimizer step at a given batch size. ``--pipeline CONFIG``
times the whole training step of a training config instead (rendering in the DataLoader
workers, then the model step) at each of ``--workers``: where a step's time goes, data or
model, and frames per second.
"""

from __future__ import annotations

import argparse

from service.commands.args import add_network_size, add_weights, on_off_values
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    add_weights(src, default_text="a random-init network, for timing only")
    add_network_size(src, "network size of the random-init model timed when --weights is not given")
    parser.add_argument("--runs", type=int, default=50, help="timed frames (batch 1) per backend")
    parser.add_argument(
        "--warmup", type=int, default=5, help="untimed frames per backend before timing"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch / ONNX Runtime threads (default: their own choice)",
    )
    parser.add_argument(
        "--backends", default="torch,onnx", help="comma-separated backends to time: torch, onnx"
    )
    parser.add_argument(
        "--onnx-spinning",
        default="1",
        metavar="1,0",
        help="ONNX Runtime's pool threads spinning between runs (1) or sleeping (0); several "
        "values: one session each, their runs alternating in blocks of 10 (default: 1, "
        "ONNX Runtime's own default; the service's is LANENAV_MODEL_SPINNING)",
    )
    parser.add_argument(
        "--train",
        type=int,
        default=0,
        metavar="BATCH",
        help="also time training steps of this batch size (0: no)",
    )
    parser.add_argument(
        "--pipeline",
        default=None,
        metavar="CONFIG",
        help="instead: time whole training steps (data + model) of this training TOML",
    )
    parser.add_argument(
        "--workers",
        default="0,1,2",
        help="with --pipeline: comma-separated train.workers values, each timed in turn",
    )
    parser.add_argument(
        "--steps", type=int, default=5, help="with --pipeline: timed steps per workers value"
    )
    parser.add_argument(
        "--rounds", type=int, default=1, help="with --pipeline: times through the workers list"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --pipeline: override a config value (as in lanenav train)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _percentiles(ms: list[float]) -> tuple[float, float]:
    import numpy as np

    a = np.asarray(ms)
    return float(np.median(a)), float(np.percentile(a, 90))


def _matmul_gflops(n: int = 2048, reps: int = 5) -> float:
    import time

    import torch

    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best / 1e9


def _time_training(cfg, batch: int, steps: int = 8) -> dict:
    """Median time of one optimiser step (forward, loss, backward, Adam) per memory format.

    The two formats' steps are interleaved, so a busy machine slows both alike and their
    ratio stays comparable (``train.channels_last`` uses the faster one on this CPU).
    """
    import time

    import numpy as np
    import torch

    from model import EgoLaneNet
    from model.losses import total_loss

    formats = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last}
    runs = {}
    for name, fmt in formats.items():
        torch.manual_seed(0)
        net = EgoLaneNet(cfg).train().to(memory_format=fmt)
        x = torch.rand(batch, 3, cfg.input_height, cfg.input_width).contiguous(memory_format=fmt)
        runs[name] = (net, torch.optim.Adam(net.parameters(), lr=1e-4), x, [])
    targets = {
        "labels": torch.randint(-1, 5, (batch, 2)),
        "vp": torch.zeros(batch, 2),
        "horizon": torch.tensor([[0.0, 1.0]]).repeat(batch, 1),
        "geo_valid": torch.ones(batch, dtype=torch.bool),
    }
    for i in range(steps + 2):
        for net, opt, x, times in runs.values():
            t = time.perf_counter()
            loss, _ = total_loss(net(x), targets, w=0.5)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if i >= 2:  # the first steps allocate
                times.append(time.perf_counter() - t)
    out = {}
    for name, (*_, times) in runs.items():
        med = float(np.median(times))
        out[name] = {"median_s": med, "samples_per_s": batch / med}
    return {
        "batch": batch,
        "steps": steps,
        "formats": out,
        "channels_last_ratio": out["channels_last"]["median_s"] / out["contiguous"]["median_s"],
    }


def _pipeline_config(args: argparse.Namespace):
    """The training config of ``--pipeline`` with its overrides, the workers values and
    the map stretches its ``map_share`` needs."""
    import dataclasses

    from model.train_config import ConfigError, load_run_config
    from service.commands.train import training_stretches

    try:
        workers = [int(w) for w in args.workers.split(",") if w.strip()]
    except ValueError:
        raise CommandError(f"bad --workers {args.workers!r}: comma-separated integers") from None
    if not workers or min(workers) < 0:
        raise CommandError("--workers needs integers >= 0")
    if args.steps < 1 or args.rounds < 1:
        raise CommandError("--steps and --rounds must be >= 1")
    try:
        run_cfg = load_run_config(args.pipeline, args.overrides)
        # timing only: the weights a run starts from do not change a step's cost
        tc = dataclasses.replace(run_cfg.train, init_weights="", backbone_init="")
        run_cfg = dataclasses.replace(run_cfg, train=tc)
        stretches = training_stretches(tc)
    except (ConfigError, ValueError, OSError) as e:
        raise CommandError(str(e)) from e
    return run_cfg, workers, stretches


def _time_pipeline(run_cfg, workers: int, steps: int, stretches) -> dict:
    """``steps`` training steps of ``run_cfg`` with ``workers`` DataLoader workers (after
    two untimed ones: worker start-up, first allocations): per step the time spent
    waiting for the batch (rendering, augmentation, collation; with workers, whatever
    they have not prefetched) and in the optimiser step, wall-clock seconds."""
    import dataclasses
    import tempfile
    import time
    from pathlib import Path

    import numpy as np
    import torch
    from torch.utils.data import DataLoader

    from model.finetune import set_train_mode

    # the step and the loader exactly as model.train.train builds them (its private
    # parts: the timed step must be the training step itself, not a copy of it)
    from model.train import _build, _Progress, _Run, make_stream

    run_cfg = dataclasses.replace(
        run_cfg, train=dataclasses.replace(run_cfg.train, workers=workers)
    )
    tc = run_cfg.train
    torch.manual_seed(tc.seed)
    parts = _build(run_cfg, "cpu", fresh=True, budget_spent=lambda: 0.0)
    loader = DataLoader(
        make_stream(run_cfg, 0, stretches),
        batch_size=tc.batch_size,
        num_workers=workers,
        persistent_workers=workers > 0,
        prefetch_factor=4 if workers > 0 else None,
    )
    data_s, model_s = [], []
    with tempfile.TemporaryDirectory() as out:
        r = _Run(run_cfg, Path(out), "cpu", parts, _Progress(), {})
        set_train_mode(parts.net, parts.frozen)
        it = iter(loader)
        for i in range(steps + 2):
            t0 = time.perf_counter()
            batch = next(it)
            t1 = time.perf_counter()
            r.step(batch)
            t2 = time.perf_counter()
            if i >= 2:
                data_s.append(t1 - t0)
                model_s.append(t2 - t1)
        del it
    step_s = float(np.sum(data_s) + np.sum(model_s)) / steps
    return {
        "workers": workers,
        "steps": steps,
        "batch": tc.batch_size,
        "data_s_per_step": float(np.mean(data_s)),
        "model_s_per_step": float(np.mean(model_s)),
        "data_share": float(np.sum(data_s)) / (step_s * steps),
        "frames_per_s": tc.batch_size / step_s,
    }


def _run_pipeline(args: argparse.Namespace) -> int:
    import json
    import os

    import torch

    run_cfg, workers, stretches = _pipeline_config(args)
    tc, mc = run_cfg.train, run_cfg.model
    if tc.threads:
        torch.set_num_threads(tc.threads)
    rows = []
    for rnd in range(args.rounds):
        for w in workers:
            row = {"round": rnd, **_time_pipeline(run_cfg, w, args.steps, stretches)}
            rows.append(row)
            if not args.json:
                print(
                    f"workers {w}: {row['data_s_per_step']:.3f} s data + "
                    f"{row['model_s_per_step']:.3f} s model per step of {row['batch']} "
                    f"({row['data_share']:.0%} waiting for data), "
                    f"{row['frames_per_s']:.1f} frames/s",
                    flush=True,
                )
    report = {
        "config": args.pipeline,
        "input_wh": [mc.input_width, mc.input_height],
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "map_share": tc.map_share,
        "dense": tc.aux_dense_weight > 0,
        "augment": tc.augment,
        "rows": rows,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(
            f"# {args.pipeline}: {mc.input_width}x{mc.input_height}, batch {tc.batch_size}, "
            f"torch threads {report['threads']} of {report['cpu_count']} cores, load average "
            + " ".join(f"{v:.1f}" for v in report["load_average"])
        )
    return 0


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import platform

    import numpy as np
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from model import EgoLanePredictor, ModelError
    from service.inference import load_network, random_network

    if args.pipeline:
        return _run_pipeline(args)
    if args.runs < 1:
        raise CommandError("--runs must be >= 1")
    spinning = on_off_values(args.onnx_spinning, "--onnx-spinning")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    try:
        if args.weights:
            net, cfg, meta = load_network(args.weights)
            source = f"weights {args.weights}"
        else:
            net, cfg, meta = random_network(args.config, seed=0)
            source = f"config {args.config} (random init: timing only)"
    except (ModelError, ValueError) as e:
        raise CommandError(str(e)) from e

    x = torch.rand(1, 3, cfg.input_height, cfg.input_width)
    with FlopCounterMode(display=False) as fc, torch.no_grad():
        net(x)
    flops = fc.get_total_flops()
    params = sum(p.numel() for p in net.parameters())
    ref = _matmul_gflops()
    rng = np.random.default_rng(0)
    frames = rng.random((args.warmup + args.runs, 1, 3, cfg.input_height, cfg.input_width))
    frames = frames.astype(np.float32)

    results = {}
    for name in [b.strip() for b in args.backends.split(",") if b.strip()]:
        if name not in ("torch", "onnx"):
            raise CommandError(f"unknown backend {name!r}")
        if name == "torch":
            preds = {"torch": EgoLanePredictor.from_network(net, meta, backend="torch")}
        else:  # one session per spinning value, named onnx (one) or onnx-spin1 / onnx-spin0
            preds = {
                "onnx"
                if len(spinning) == 1
                else f"onnx-spin{int(v)}": EgoLanePredictor.from_network(
                    net, meta, backend="onnx", intra_op_threads=args.threads, onnx_spinning=v
                )
                for v in spinning
            }
        for label, ms in _alternating_latencies_ms(preds, frames, args.warmup).items():
            med, p90 = _percentiles(ms)
            results[label] = {
                "median_ms": med,
                "p90_ms": p90,
                "gflops_per_s": flops / (med / 1e3) / 1e9,
            }

    train = None
    if args.train:
        train = _time_training(cfg, args.train)

    report = {
        "source": source,
        "input_wh": [cfg.input_width, cfg.input_height],
        "base_width": cfg.base_width,
        "params_m": params / 1e6,
        "gflop_per_frame": flops / 1e9,
        "reference_matmul_gflops_per_s": ref,
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "runs": args.runs,
        "backends": results,
        "train": train,
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0


def _alternating_latencies_ms(preds: dict, frames, warmup: int, block: int = 10) -> dict:
    """:func:`_latencies_ms` of each predictor, ``block`` frames of one, then of the next
    (after each one's warm-up), so that a busy machine slows all alike."""
    if len(preds) == 1:
        ((label, pred),) = preds.items()
        return {label: _latencies_ms(pred, frames, warmup)}
    for pred in preds.values():
        _latencies_ms(pred, frames[:warmup], warmup)
    timed = frames[warmup:]
    out: dict = {label: [] for label in preds}
    for a in range(0, len(timed), block):
        for label, pred in preds.items():
            out[label] += _latencies_ms(pred, timed[a : a + block], 0)
    return out


def _latencies_ms(pred, frames, warmup: int) -> list[float]:
    """Milliseconds of each of ``frames`` (1, 3, H, W) through ``pred``'s raw network
    call, the first ``warmup`` untimed."""
    import time

    ms = []
    for i, f in enumerate(frames):
        t = time.perf_counter()
        pred.run_raw(f)
        if i >= warmup:
            ms.append((time.perf_counter() - t) * 1e3)
    return ms


def _print_report(report: dict) -> None:
    """The report as the lines ``lanenav bench model`` prints without ``--json``."""
    w, h = report["input_wh"]
    flops, ref = report["gflop_per_frame"] * 1e9, report["reference_matmul_gflops_per_s"]
    print(
        f"EgoLaneNet {report['source']}: input {w}x{h}, "
        f"base_width {report['base_width']}, {report['params_m']:.2f} M params"
    )
    print(
        f"FLOPs/frame: {flops / 1e9:.3f} GFLOP;  reference matmul 2048^2: {ref:.1f} GFLOP/s;"
        f"  threads {report['threads']} of {report['cpu_count']} cores"
    )
    print(f"{'backend':8s} {'median ms':>10s} {'p90 ms':>8s} {'GFLOP/s':>8s} {'of ref':>7s}")
    for name, r in report["backends"].items():
        print(
            f"{name:8s} {r['median_ms']:10.2f} {r['p90_ms']:8.2f} {r['gflops_per_s']:8.1f} "
            f"{r['gflops_per_s'] / ref:7.1%}"
        )
    train = report["train"]
    if train:
        for fmt, r in train["formats"].items():
            print(
                f"train step (batch {train['batch']}, {fmt}): {r['median_s']:.3f} s, "
                f"{r['samples_per_s']:.1f} samples/s"
            )
        print(f"channels_last / contiguous step time: {train['channels_last_ratio']:.3f}")
