"""The ``lanenav`` command line.

Each subcommand lives in its own module under ``service/commands/`` and exposes
``add_arguments(parser)`` and ``run(args) -> int``. Command modules import heavy
dependencies (torch, cv2, shapely) inside ``run`` so that ``lanenav --help`` stays fast.
``lanenav bench TARGET`` dispatches to ``service/commands/bench_<target>.py``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

# (subcommand, module under service.commands, one-line help)
COMMANDS: list[tuple[str, str, str]] = [
    ("serve", "serve", "run the HTTP service (POST /localize)"),
    ("predict", "predict", "predict the ego lane of one image, print JSON"),
    ("export", "export", "export the model to ONNX"),
    ("synth", "synth", "render a synthetic split to JPEG frames + labels.jsonl"),
    ("train", "train", "train EgoLaneNet from a TOML config"),
    ("eval", "evaluate", "evaluate weights on the synthetic splits (Table I)"),
    ("eval-real", "eval_real", "sanity-check weights on real frames with lane-line labels"),
    ("demo-map", "demo_map", "write the deterministic Lanelet2 demo map"),
    ("simulate-drive", "simulate_drive", "render a simulated drive on an HD map"),
    ("correct", "correct", "correct a recorded drive offline (HMM over lanes)"),
    ("score", "score", "score a corrected drive against its truth"),
    ("openapi", "openapi", "write the OpenAPI document of the app"),
]

BENCH_TARGETS: list[tuple[str, str]] = [
    ("model", "latency and FLOP/s of the network per backend"),
    ("synth", "synthetic frames per second per core"),
    ("map", "map match + snap fixes per second"),
    ("service", "HTTP latency and throughput against a local server"),
]


def _load(module: str):
    return importlib.import_module(f"service.commands.{module}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lanenav", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        try:
            mod = _load(module)
        except ModuleNotFoundError as e:
            if e.name != f"service.commands.{module}":
                raise
            continue  # not built yet
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    bench = sub.add_parser("bench", help="benchmarks (figures go to docs/BENCHMARKS.md)")
    bench_sub = bench.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target, help_text in BENCH_TARGETS:
        try:
            mod = _load(f"bench_{target}")
        except ModuleNotFoundError as e:
            if e.name != f"service.commands.bench_{target}":
                raise
            continue
        p = bench_sub.add_parser(target, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
