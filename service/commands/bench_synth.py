"""``lanenav bench synth``: synthetic frames per second per core.

Rendering runs single-threaded (``cv2.setNumThreads(1)``, one torch thread); the figure
is frames per CPU-second of this process, which is what one core delivers even when the
machine is shared (wall-clock rate is printed too).
"""

from __future__ import annotations

import argparse

from service.commands.args import add_look
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frames", type=int, default=200, help="frames rendered per size and split"
    )
    parser.add_argument(
        "--sizes", default="384x256,192x128", help="comma-separated frame sizes WxH, pixels"
    )
    parser.add_argument(
        "--splits",
        default="mms-urban,phone-horizontal,phone-vertical",
        help="comma-separated split names (see `lanenav synth --help`)",
    )
    parser.add_argument(
        "--augment", action="store_true", help="include the training augmentation in the timing"
    )
    add_look(parser, "one look family (default: the training families mixed)")
    parser.add_argument(
        "--dense", action="store_true", help="also draw the dense lane map of every frame"
    )
    parser.add_argument(
        "--map",
        default=None,
        metavar="FILE",
        help="draw the road geometry from this HD map (stretches sampled once, not timed)",
    )
    parser.add_argument(
        "--profile",
        type=int,
        default=0,
        metavar="N",
        help="also print the N functions with the most own time (cProfile; its overhead "
        "inflates Python-heavy functions, so read shares, not milliseconds)",
    )
    parser.add_argument(
        "--views",
        type=int,
        default=1,
        help="views per generated scene (SynthStream views_per_scene)",
    )


def run(args: argparse.Namespace) -> int:
    import json
    import platform

    import cv2

    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    sizes, splits = _sizes_and_splits(args)
    stretches = _map_stretches(args.map)
    for size in sizes:
        for split in splits:
            print(json.dumps(_time_split(args, split, size, stretches)), flush=True)
    print(
        f"# {platform.processor() or platform.machine()}, python {platform.python_version()}, augment={args.augment}"
    )
    return 0


def _sizes_and_splits(args: argparse.Namespace) -> tuple[list[tuple[int, ...]], list[str]]:
    from model.synth.splits import SPLITS

    try:
        sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",")]
    except ValueError:
        raise CommandError(f"error: bad --sizes {args.sizes!r}") from None
    splits = args.splits.split(",")
    for s in splits:
        if s not in SPLITS:
            raise CommandError(f"error: unknown split {s!r}")
    if args.views < 1:
        raise CommandError("error: --views must be at least 1")
    if args.frames < 1:
        raise CommandError("error: --frames must be at least 1")
    return sizes, splits


def _map_stretches(map_path: str | None) -> list | None:
    """64 stretches of the ``--map`` (seed 0), None without one."""
    if map_path is None:
        return None
    import numpy as np

    from mapmatch import MapMatchError, load_map
    from service.datagen.stretches import sample_stretches

    try:
        hdmap = load_map(map_path)
    except (MapMatchError, OSError, ValueError) as e:
        raise CommandError(f"error: {e}") from e
    stretches = sample_stretches(hdmap, 64, np.random.default_rng(0))
    if not stretches:
        raise CommandError(f"error: {map_path}: no usable road")
    return stretches


def _time_split(
    args: argparse.Namespace, split: str, size: tuple[int, ...], stretches: list | None
) -> dict:
    """Render ``args.frames`` frames of ``split`` at ``size`` (after 3 untimed warm-up
    frames); the row of figures printed for them."""
    import time
    from pathlib import Path

    from model.synth.augment import augment_frame
    from model.synth.dataset import render_setup, resample_view, sample_map_setup, sample_setup
    from model.synth.splits import frame_rng

    def setup_of(rng, i):
        if stretches is None:
            return sample_setup(split, rng, size, look=args.look)
        return sample_map_setup(stretches[i % len(stretches)], split, rng, size, look=args.look)

    for i in range(3):  # warm-up
        rng = frame_rng(split, "val", 99, i)
        render_setup(setup_of(rng, i), rng, size, dense=args.dense)

    def frames() -> None:
        setup = None
        for i in range(args.frames):
            rng = frame_rng(split, "train", 7, i)
            if i % args.views == 0:
                setup = setup_of(rng, i)
                view = setup
            else:
                view = resample_view(setup, rng, size)
            img, lab = render_setup(view, rng, size, dense=args.dense)
            if args.augment:
                augment_frame(img, lab, rng)

    c0, w0 = time.process_time(), time.perf_counter()
    frames()
    cpu = time.process_time() - c0
    wall = time.perf_counter() - w0
    if args.profile > 0:
        _print_profile(frames, args.profile, f"{split} {size[0]}x{size[1]}")
    return {
        "split": split,
        "size": f"{size[0]}x{size[1]}",
        "frames": args.frames,
        "views_per_scene": args.views,
        "look": args.look or "mixed",
        "dense": args.dense,
        "map": args.map and Path(args.map).name,
        "fps_per_core": round(args.frames / cpu, 1),
        "fps_wall": round(args.frames / wall, 1),
        "ms_per_frame_cpu": round(1000 * cpu / args.frames, 2),
    }


def _print_profile(frames, top: int, title: str) -> None:
    """Run ``frames()`` again under cProfile and print the ``top`` functions by own time,
    as shares of the profiled total, with their cumulative shares."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.runcall(frames)
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = sum(v[2] for v in stats.values())
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    print(f"# profile {title}: own time share, cumulative share, calls, function")
    for (file, line, name), (_, nc, tt, ct, _) in rows:
        where = f"{file.rsplit('/', 3)[-1] if '/' in file else file}:{line}" if line else file
        print(f"#  {tt / total:6.1%} {ct / total:7.1%} {nc:8d}  {name} ({where})")
