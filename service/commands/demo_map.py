"""``lanenav demo-map --out FILE.osm``: write the deterministic Lanelet2 demo city map."""

from __future__ import annotations

import argparse

from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output Lanelet2 .osm file (overwritten)")


def run(args: argparse.Namespace) -> int:
    from mapmatch.demo_map import generate_demo_map

    text = generate_demo_map()
    try:
        with open(args.out, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
    except OSError as e:
        raise CommandError(f"cannot write {args.out}: {e.strerror}") from e
    print(f"wrote {args.out} ({len(text.encode())} bytes)")
    return 0
