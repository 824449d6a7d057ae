"""Command-line options that several ``lanenav`` commands share, declared once.

Each helper adds one option to a parser (or an argument group, e.g. a mutually exclusive
one) with one spelling, one type and one help text; a command says only what differs:
what the default is (``default_text``) and which files it takes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

SHIPPED_WEIGHTS_TEXT = "the shipped model, model/weights/default.pt"


def add_weights(
    parser: argparse.ArgumentParser | argparse._ActionsContainer,
    *,
    onnx: bool = False,
    default_text: str = SHIPPED_WEIGHTS_TEXT,
    what: str = "checkpoint",
) -> None:
    """``--weights FILE`` (a ``Path``, None when not given): a checkpoint ``.pt`` (or an
    ``.onnx`` file where ``onnx``); ``default_text`` says what None means."""
    kinds = ".pt or .onnx" if onnx else ".pt"
    parser.add_argument(
        "--weights", type=Path, default=None, help=f"{what} {kinds} (default: {default_text})"
    )


def add_map_origin(
    parser: argparse.ArgumentParser | argparse._ActionsContainer,
    *,
    default_text: str | None = None,
) -> None:
    """``--map-origin LAT,LON`` (the text, None when not given; ``mapmatch.parse_origin``
    reads it): where a map in metres without a usable georeference lies."""
    help_text = (
        "degrees where the map's local (0, 0) lies, for maps in metres without a usable "
        "georeference (CARLA OpenDRIVE, Lanelet2 with only local_x/local_y)"
    )
    if default_text:
        help_text += f"; default: {default_text}"
    parser.add_argument("--map-origin", default=None, metavar="LAT,LON", help=help_text)
