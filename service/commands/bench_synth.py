"""``lanenav bench synth``: synthetic frames per second per core.

Rendering runs single-threaded (``cv2.setNumThreads(1)``, one torch thread); the figure
is frames per CPU-second of this process, which is what one core delivers even when the
machine is shared (wall-clock rate is printed too). ``--against DIR`` times another
tree's renderer frame by frame beside this one (the ratio of two renderers under the same
load, and whether they drew the same frames); ``--profile N`` prints where the time goes.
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
        "--against",
        default=None,
        metavar="DIR",
        help="also time the renderer of the source tree DIR (e.g. a git worktree of main), "
        "each frame right after this one's, so both see the same load; adds its rate and "
        "the speed-up to each row",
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
    against = _renderer_of(args.against) if args.against else None
    for size in sizes:
        for split in splits:
            row = _time_split(args, split, size, stretches, against)
            print(json.dumps(row), flush=True)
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
    args: argparse.Namespace,
    split: str,
    size: tuple[int, ...],
    stretches: list | None,
    against=None,
) -> dict:
    """Render ``args.frames`` frames of ``split`` at ``size`` (after 3 untimed warm-up
    frames); the row of figures printed for them. With ``against`` (the modules of
    :func:`_renderer_of` another tree), each frame is rendered by it too, right after this
    renderer's, and both CPU times are summed apart."""
    import time
    from pathlib import Path

    from model.synth import augment, dataset, splits

    ours = _frame_renderer(args, split, size, stretches, (augment, dataset, splits))
    theirs = None
    if against is not None:
        theirs = _frame_renderer(args, split, size, stretches, against)
    for draw in (ours, theirs):
        if draw is not None:
            draw.warm_up()
    cpu = [0.0, 0.0]
    same = 0  # frames both renderers drew identically (image, labels, lane map)
    clock = time.process_time
    w0 = time.perf_counter()
    for i in range(args.frames):
        c0 = clock()
        mine = ours(i)
        c1 = clock()
        cpu[0] += c1 - c0
        if theirs is not None:
            other = theirs(i)
            cpu[1] += clock() - c1
            same += _same_frame(mine, other)
    wall = time.perf_counter() - w0
    if args.profile > 0:
        _print_profile(ours, args.frames, args.profile, f"{split} {size[0]}x{size[1]}")
    row = {
        "split": split,
        "size": f"{size[0]}x{size[1]}",
        "frames": args.frames,
        "views_per_scene": args.views,
        "look": args.look or "mixed",
        "dense": args.dense,
        "map": args.map and Path(args.map).name,
        "fps_per_core": round(args.frames / cpu[0], 1),
        "fps_wall": round(args.frames / wall, 1),
        "ms_per_frame_cpu": round(1000 * cpu[0] / args.frames, 2),
    }
    if theirs is not None:
        row["against"] = args.against
        row["against_fps_per_core"] = round(args.frames / cpu[1], 1)
        row["speedup"] = round(cpu[1] / cpu[0], 3)
        row["identical_frames"] = same
    return row


def _same_frame(a, b) -> bool:
    """Whether two ``(image, FrameLabels)`` frames are equal in pixels, labels and lane map
    (labels as their JSON text, so that NaN fields, e.g. an unknown lane width, compare
    equal)."""
    import json

    import numpy as np

    (ia, la), (ib, lb) = a, b
    maps = (la.lane_map is None and lb.lane_map is None) or (
        la.lane_map is not None
        and lb.lane_map is not None
        and np.array_equal(la.lane_map, lb.lane_map)
    )
    same_labels = json.dumps(la.to_dict(), sort_keys=True) == json.dumps(
        lb.to_dict(), sort_keys=True
    )
    return bool(np.array_equal(ia, ib) and same_labels and maps)


class _frame_renderer:
    """Frame ``i`` of the timed sequence (scene every ``--views`` frames, render, optional
    augmentation) with one renderer's modules ``(augment, dataset, splits)``."""

    def __init__(self, args, split, size, stretches, modules) -> None:
        self.args, self.split, self.size, self.stretches = args, split, size, stretches
        self.augment, self.dataset, self.splits = modules
        self.setup = None

    def _setup_of(self, rng, i):
        a, ds = self.args, self.dataset
        if self.stretches is None:
            return ds.sample_setup(self.split, rng, self.size, look=a.look)
        st = self.stretches[i % len(self.stretches)]
        return ds.sample_map_setup(st, self.split, rng, self.size, look=a.look)

    def warm_up(self) -> None:
        for i in range(3):
            rng = self.splits.frame_rng(self.split, "val", 99, i)
            self.dataset.render_setup(self._setup_of(rng, i), rng, self.size, dense=self.args.dense)

    def __call__(self, i: int):
        a, ds = self.args, self.dataset
        rng = self.splits.frame_rng(self.split, "train", 7, i)
        if i % a.views == 0:
            self.setup = view = self._setup_of(rng, i)
        else:
            view = ds.resample_view(self.setup, rng, self.size)
        img, lab = ds.render_setup(view, rng, self.size, dense=a.dense)
        if a.augment:
            img, lab, _ = self.augment.augment_frame(img, lab, rng)
        return img, lab


def _renderer_of(tree: str):
    """``(augment, dataset, splits)`` of the renderer ``tree/model/synth`` (another
    checkout, e.g. ``git worktree add /tmp/main main``), imported beside this one: its
    modules are loaded under the same names with ``model``'s path pointed at the tree,
    then this package's modules are put back, so each renderer keeps its own code.
    Modules outside ``model.synth`` already loaded (``model.geometry``, ...) are shared."""
    import importlib
    import sys
    from pathlib import Path

    import model

    root = Path(tree) / "model"
    if not (root / "synth" / "dataset.py").is_file():
        raise CommandError(f"error: --against {tree}: no model/synth/dataset.py there")

    def ours(name: str) -> bool:
        return name == "model.synth" or name.startswith("model.synth.")

    saved = {k: v for k, v in sys.modules.items() if ours(k)}
    saved_path, saved_attr = list(model.__path__), model.__dict__.get("synth")
    for k in saved:
        del sys.modules[k]
    model.__path__[:] = [str(root), *saved_path]
    try:
        mods = tuple(
            importlib.import_module(f"model.synth.{m}") for m in ("augment", "dataset", "splits")
        )
    except (ImportError, SyntaxError) as e:
        raise CommandError(f"error: --against {tree}: its renderer does not import: {e}") from e
    finally:
        for k in [k for k in sys.modules if ours(k)]:
            del sys.modules[k]
        sys.modules.update(saved)
        model.__path__[:] = saved_path
        if saved_attr is not None:
            model.synth = saved_attr
    return mods


def _print_profile(draw, frames: int, top: int, title: str) -> None:
    """Render the ``frames`` frames of ``draw`` again under cProfile and print the ``top``
    functions by own time, as shares of the profiled total, with their cumulative shares."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    for i in range(frames):
        draw(i)
    prof.disable()
    stats = pstats.Stats(prof).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = sum(v[2] for v in stats.values())
    rows = sorted(stats.items(), key=lambda kv: -kv[1][2])[:top]
    print(f"# profile {title}: own time share, cumulative share, calls, function")
    for (file, line, name), (_, nc, tt, ct, _) in rows:
        where = f"{file.rsplit('/', 3)[-1] if '/' in file else file}:{line}" if line else file
        print(f"#  {tt / total:6.1%} {ct / total:7.1%} {nc:8d}  {name} ({where})")
