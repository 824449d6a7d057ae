"""``lanenav bench model``: latency, FLOPs and achieved FLOP/s of EgoLaneNet per backend.

Prints, per backend (torch eager, ONNX Runtime CPU), median and p90 ms per frame at
batch 1, FLOPs per frame (``torch.utils.flop_counter.FlopCounterMode``, multiply-add = 2
FLOPs), achieved GFLOP/s, and a reference GFLOP/s of a large float32 matrix product
measured in the same run (the machine's practical ceiling). Optionally (``--train``)
training samples/s of one optimizer step at a given batch size.
"""

from __future__ import annotations

import argparse

from service.commands.args import add_network_size, add_weights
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
        "--train",
        type=int,
        default=0,
        metavar="BATCH",
        help="also time training steps of this batch size (0: no)",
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


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import platform

    import numpy as np
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from model import EgoLanePredictor, ModelError
    from service.inference import load_network, random_network

    if args.runs < 1:
        raise CommandError("--runs must be >= 1")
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
        pred = EgoLanePredictor.from_network(net, meta, backend=name, intra_op_threads=args.threads)
        med, p90 = _percentiles(_latencies_ms(pred, frames, args.warmup))
        results[name] = {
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
