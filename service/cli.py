"""The ``lanenav`` command line.

Each subcommand lives in its own module under ``service/commands/`` and exposes
``add_arguments(parser)`` and ``run(args) -> int``; a command refuses bad input by
raising ``CommandError`` (``service/commands/errors.py``), which :func:`main` prints as one
line and turns into exit status 2. Command modules import heavy
dependencies (torch, cv2, shapely) inside ``run`` so that ``lanenav --help`` stays fast.
``lanenav bench TARGET`` dispatches to ``service/commands/bench_<target>.py``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import textwrap
from importlib import metadata

from service.commands.errors import CommandError

DESCRIPTION = (
    "lanenav: lane-level navigation from one camera frame and a coarse GNSS fix "
    "(ego-lane network + vector HD map). Run `lanenav COMMAND --help` for the options "
    "of one command; the README's quick start shows a first session."
)

# (subcommand, module under service.commands, one-line help)
COMMANDS: list[tuple[str, str, str]] = [
    ("serve", "serve", "run the HTTP service (POST /localize)"),
    ("predict", "predict", "predict the ego lane of one image, print JSON"),
    ("export", "export", "export the model to ONNX"),
    ("synth", "synth", "render a synthetic split to JPEG frames + labels.jsonl"),
    ("map-bank", "map_bank", "cut training stretches from real HD maps into a bank"),
    ("train", "train", "train EgoLaneNet from a TOML config"),
    ("eval", "evaluate", "evaluate weights on the synthetic splits (Table I)"),
    ("eval-real", "eval_real", "sanity-check weights on real frames with lane-line labels"),
    ("calibrate", "calibrate", "fit the lane-likelihood calibration of weights on val frames"),
    ("fit-domain", "fit_domain", "fit the out-of-domain check of weights on rendered frames"),
    ("demo-map", "demo_map", "write the deterministic Lanelet2 demo map"),
    ("map-info", "map_info", "format, origin, bounds, lanes and load warnings of a map file"),
    ("simulate-drive", "simulate_drive", "render a simulated drive on an HD map"),
    ("correct", "correct", "correct a recorded drive offline (HMM over lanes)"),
    ("autolabel", "autolabel", "label drives from the map and the fix (no camera) for training"),
    ("adapt", "adapt", "re-estimate the backbone's batch-norm statistics on unlabelled frames"),
    ("score", "score", "score a corrected drive against its truth"),
    ("openapi", "openapi", "write the OpenAPI document of the app"),
]

BENCH_TARGETS: list[tuple[str, str]] = [
    ("model", "latency and FLOP/s of the network per backend"),
    ("synth", "synthetic frames per second per core"),
    ("map", "map match + snap fixes per second"),
    ("service", "HTTP latency and throughput against a local server"),
    ("fusion", "lane accuracy of GNSS, camera and their fusion at several fix noises"),
    ("autolabel", "label quality of lanenav autolabel on simulated drives over the threshold"),
    ("lanes", "lane accuracy of the lane model on real trajectories with simulated GNSS error"),
]


def _load(module: str):
    return importlib.import_module(f"service.commands.{module}")


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to an option's help, like
    ``argparse.ArgumentDefaultsHelpFormatter``, but only where it tells something:
    not for ``None`` (the help says what "not given" means), not for flags, and not when
    the help already names its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        default = action.default
        if (
            "default" in help_text
            or default is None
            or default is argparse.SUPPRESS
            or isinstance(default, bool)
            or default == []
            or not (action.option_strings or action.nargs in ("?", "*"))
        ):
            return help_text
        if isinstance(default, tuple) and len(default) == 2 and action.metavar == "WxH":
            return f"{help_text} (default: {default[0]}x{default[1]})"
        if isinstance(default, list | tuple):  # nargs="+" and the like: as typed
            return f"{help_text} (default: {' '.join(map(str, default))})"
        return f"{help_text} (default: %(default)s)"

    def _split_lines(self, text: str, width: int) -> list[str]:
        # argparse wraps at hyphens, which splits names such as phone-front
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


def _version() -> str:
    try:
        return metadata.version("lanenav")
    except metadata.PackageNotFoundError:  # running from a tree that was never installed
        return "unknown (not installed)"


def _add_command(sub, name: str, help_text: str, mod, *, prefix: str = "") -> None:
    p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=HelpFormatter)
    mod.add_arguments(p)
    p.set_defaults(_run=mod.run, _command=f"{prefix}{name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lanenav", description=DESCRIPTION, formatter_class=HelpFormatter
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module, help_text in COMMANDS:
        _add_command(sub, name, help_text, _load(module))
    bench = sub.add_parser(
        "bench",
        help="benchmarks (figures go to docs/BENCHMARKS.md)",
        description="benchmarks (figures go to docs/BENCHMARKS.md)",
        formatter_class=HelpFormatter,
    )
    bench_sub = bench.add_subparsers(dest="target", required=True, metavar="TARGET")
    for target, help_text in BENCH_TARGETS:
        _add_command(bench_sub, target, help_text, _load(f"bench_{target}"), prefix="bench ")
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
    except CommandError as e:
        print(f"lanenav {args._command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
