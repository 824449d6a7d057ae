"""Command-line options that several ``lanenav`` commands share, declared once.

Each helper adds one option to a parser (or an argument group, e.g. a mutually exclusive
one) with one spelling, one type and one help text; a command says only what differs:
what the default is (``default_text``) and which files it takes.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from service.commands.errors import CommandError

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


def add_frame_sources(
    parser: argparse.ArgumentParser, *, images_help: str, video_help: str
) -> None:
    """``--images DIR`` or ``--video FILE`` (Paths, None when not given; one at most) and
    ``--video-offset S``: where the camera frames of a recorded drive come from."""
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--images", type=Path, help=images_help)
    src.add_argument("--video", type=Path, help=video_help)
    parser.add_argument(
        "--video-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="seconds into the video at which the first fix was taken",
    )


# The look families of model.synth.look.LOOK_FAMILIES and the mounts of
# model.synth.mounts.MOUNT_NAMES (tests keep them equal): listed here so that
# `lanenav --help` does not import the renderer.
LOOK_CHOICES = ("classic", "plain", "photo", "wild")
MOUNT_CHOICES = ("roof", "dashboard", "windscreen")


def add_look(parser: argparse.ArgumentParser | argparse._ActionsContainer, help_text: str) -> None:
    """``--look FAMILY`` (None when not given); ``help_text`` says what it does here."""
    parser.add_argument("--look", choices=LOOK_CHOICES, default=None, help=help_text)


def add_mount(parser: argparse.ArgumentParser | argparse._ActionsContainer, help_text: str) -> None:
    """``--mount`` (default ``roof``): the camera mount of a simulated vehicle."""
    parser.add_argument("--mount", choices=MOUNT_CHOICES, default="roof", help=help_text)


def add_network_size(
    parser: argparse.ArgumentParser | argparse._ActionsContainer, help_text: str
) -> None:
    """``--config lite|paper`` (default ``lite``): the size of an untrained network
    (``service.inference.random_network``)."""
    parser.add_argument("--config", choices=("lite", "paper"), default="lite", help=help_text)


def split_names(text: str, known: Sequence[str]) -> list[str]:
    """The splits a ``--splits`` value names: ``all`` (every one of ``known``) or a
    comma-separated list; :class:`CommandError` for an unknown name or an empty list.
    ``known`` comes from the caller (``model.synth.SPLITS``), so that ``lanenav --help``
    does not import the renderer."""
    if text == "all":
        return list(known)
    splits = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in splits if s not in known]
    if unknown or not splits:
        raise CommandError(
            f"unknown split(s) {', '.join(unknown) or repr(text)}; choose from {', '.join(known)}"
        )
    return splits


def on_off_values(text: str, flag: str) -> list[bool]:
    """A comma-separated list of ``1`` (on) and ``0`` (off), each value once (``--spinning
    1,0``); anything else is one line naming ``flag``."""
    values = [v.strip() for v in text.split(",") if v.strip()]
    if not values or any(v not in ("0", "1") for v in values) or len(set(values)) < len(values):
        raise CommandError(f"bad {flag} {text!r}: 1 (spin), 0 (sleep) or 1,0")
    return [v == "1" for v in values]


def add_map_share(parser: argparse.ArgumentParser | argparse._ActionsContainer) -> None:
    """``--map-share`` and ``--map-bank``: draw the rendered frames as the checkpoint's
    training frames were drawn (``train.map_share`` of them on training-map stretches)."""
    parser.add_argument(
        "--map-share",
        type=float,
        default=None,
        help="share of the frames on real road geometry of the training maps (default: the "
        "checkpoint's train.map_share, as its training frames)",
    )
    parser.add_argument(
        "--map-bank",
        default="runs/bank_train.npz",
        help="stretch bank of the training maps (built from them when missing)",
    )


def map_share_of(args: argparse.Namespace, meta: dict | None) -> tuple[float, list | None]:
    """``(map_share, stretches)`` for ``add_map_share``'s options: ``--map-share`` or the
    checkpoint's ``training_data.map_share`` (0 for checkpoints that predate it), and the
    training maps' stretches when the share is above 0."""
    map_share = args.map_share
    if map_share is None:
        map_share = float(((meta or {}).get("training_data") or {}).get("map_share") or 0.0)
    if not 0.0 <= map_share <= 1.0:
        raise CommandError(f"--map-share must be in [0, 1], got {map_share}")
    if map_share <= 0:
        return 0.0, None
    from types import SimpleNamespace

    from service.commands.train import training_stretches

    try:
        stretches = training_stretches(SimpleNamespace(map_share=map_share, map_bank=args.map_bank))
    except (OSError, ValueError) as e:
        raise CommandError(f"{e} (or pass --map-share 0)") from e
    return map_share, stretches
