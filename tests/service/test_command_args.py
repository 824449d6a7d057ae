"""Options shared by several commands are declared once (``service/commands/args.py``)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from service.cli import build_parser
from service.commands.args import add_map_origin, add_weights, split_names
from service.commands.errors import CommandError

# every command has adopted the helpers
NOT_YET: set[str] = set()


def _subparsers(parser: argparse.ArgumentParser, prefix: str = ""):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, f"{prefix}{name} ")
    if prefix:
        yield prefix.strip(), parser


def _option(parser: argparse.ArgumentParser, flag: str):
    return next((a for a in parser._actions if flag in a.option_strings), None)


def test_weights__one_type_and_help_shape_in_every_command() -> None:
    seen = []
    for name, p in _subparsers(build_parser()):
        opt = _option(p, "--weights")
        if opt is None or name in NOT_YET:
            continue
        seen.append(name)
        assert opt.type is Path and opt.default is None, name
        assert opt.help.startswith("checkpoint .pt") and "(default: " in opt.help, name
    assert len(seen) >= 8, seen


def test_map_origin__one_declaration() -> None:
    for name, p in _subparsers(build_parser()):
        opt = _option(p, "--map-origin")
        if opt is None or name in NOT_YET:
            continue
        assert opt.metavar == "LAT,LON" and opt.default is None, name
        assert opt.help.startswith("degrees where the map's local (0, 0) lies"), name


def test_helpers__parse_and_state_their_default() -> None:
    p = argparse.ArgumentParser()
    add_weights(p, onnx=True, default_text="X")
    add_map_origin(p, default_text="Y")
    a = p.parse_args(["--weights", "w.onnx", "--map-origin", "49.0,8.4"])
    assert a.weights == Path("w.onnx") and a.map_origin == "49.0,8.4"
    assert p.parse_args([]).weights is None
    opt = _option(p, "--weights")
    assert opt.help == "checkpoint .pt or .onnx (default: X)"
    assert _option(p, "--map-origin").help.endswith("; default: Y")


def test_mount_choices__are_the_model_mounts() -> None:
    from model.synth.mounts import MOUNT_NAMES, NOMINAL_MOUNTS
    from service.commands.args import MOUNT_CHOICES

    assert tuple(MOUNT_CHOICES) == MOUNT_NAMES == tuple(NOMINAL_MOUNTS)


def test_split_names__all_a_list_and_refusals() -> None:
    known = ("mms-urban", "phone-pan")
    assert split_names("all", known) == ["mms-urban", "phone-pan"]
    assert split_names(" phone-pan , mms-urban,", known) == ["phone-pan", "mms-urban"]
    with pytest.raises(CommandError, match=r"unknown split\(s\) nope; choose from mms-urban"):
        split_names("mms-urban,nope", known)
    with pytest.raises(CommandError, match="unknown split"):
        split_names(" , ", known)
