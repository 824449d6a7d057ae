"""The ``lanenav`` parser: plain-text help, ``--version``, a help line on every option."""

from __future__ import annotations

import argparse
from importlib import metadata

import pytest

from service.cli import build_parser, main


def _subparsers(parser: argparse.ArgumentParser, path: str = "lanenav"):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _subparsers(sub, f"{path} {name}")


def test_cli__version_prints_the_installed_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"lanenav {metadata.version('lanenav')}"


def test_cli__top_level_help_is_plain_text():
    text = build_parser().format_help()
    assert "``" not in text and ":class:" not in text
    assert "--version" in text


def test_cli__every_option_of_every_command_has_a_help_line():
    missing = []
    for path, parser in _subparsers(build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction | argparse._HelpAction):
                continue
            if not (action.help or "").strip():
                missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, "options without help: " + ", ".join(missing)


def test_cli__help_shows_defaults_and_renders_for_every_command():
    for path, parser in _subparsers(build_parser()):
        text = parser.format_help()  # raises on a bad %-placeholder in a help string
        assert "(default: None)" not in text, path
        assert "(default: [" not in text and "(default: (" not in text, path
    sim = dict(_subparsers(build_parser()))["lanenav simulate-drive"].format_help()
    assert "(default: 384x256)" in sim and "(default: 30.0)" in sim


def test_cli__synth_split_help_lists_the_split_names():
    from model.synth import SPLITS

    synth = dict(_subparsers(build_parser()))["lanenav synth"]
    (split,) = [a for a in synth._actions if "--split" in a.option_strings]
    assert "DESIGN.md" not in split.help
    # the help text itself: argparse wraps lines at hyphens
    assert [n for n in SPLITS if n not in split.help] == []


def test_map_info__demo_map_summary(capsys):
    import json

    from mapmatch.demo_map import demo_map_path
    from service.cli import main

    assert main(["map-info", str(demo_map_path()), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "Lanelet2 OSM" and info["map_precision"] == "surveyed"
    assert info["lanes"] == 320 and 0 < info["carriageways"] < info["lanes"]
    b = info["bounds"]
    assert b["south"] < info["origin"]["lat"] < b["north"]
    assert b["west"] < info["origin"]["lon"] < b["east"]
    assert info["warnings"] == []
    assert main(["map-info", str(demo_map_path())]) == 0
    text = capsys.readouterr().out
    assert "format         Lanelet2 OSM" in text and "warnings       0" in text


def test_map_info__lists_every_warning_and_refuses_bad_files(tmp_path, capsys):
    from service.cli import main
    from tests.mapmatch.test_loading import _two_lane_osm

    bad = [
        f"<relation id='{2000 + k}'><member type='way' ref='100' role='left' /><tag k='type' "
        "v='lanelet' /><tag k='subtype' v='road' /></relation>"
        for k in range(5)
    ]
    p, _ = _two_lane_osm(tmp_path, bad)
    assert main(["map-info", str(p)]) == 0
    text = capsys.readouterr().out
    assert "warnings       5" in text and all(f"200{k}" in text for k in range(5))
    assert main(["map-info", str(p), "--max-warnings", "2"]) == 0
    assert "... 3 more" in capsys.readouterr().out

    (tmp_path / "x.json").write_text("[1, 2]")
    assert main(["map-info", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanenav map-info:") and "supported map formats" in err
    assert len(err.strip().splitlines()) == 1


def test_cli__command_error_is_one_line_and_exit_2(capsys, tmp_path):
    # a command refuses through CommandError; main names the command (bench included)
    assert main(["map-info", str(tmp_path / "missing.osm"), "--max-warnings", "-1"]) == 2
    assert capsys.readouterr().err == "lanenav map-info: --max-warnings must be >= 0\n"
    assert main(["bench", "map", "--fixes", "5"]) == 2
    assert capsys.readouterr().err == "lanenav bench map: --fixes must be >= 100\n"


def test_cli__command_error_from_a_raising_command(monkeypatch, capsys):
    from service.commands import demo_map
    from service.commands.errors import CommandError

    def refuse(args):
        raise CommandError("no room for the map")

    monkeypatch.setattr(demo_map, "run", refuse)
    assert main(["demo-map", "--out", "x.osm"]) == 2
    assert capsys.readouterr().err == "lanenav demo-map: no room for the map\n"


def test_bench_synth__missing_map_is_one_line_not_a_traceback(capsys, tmp_path):
    # regression: a map that does not load ended `lanenav bench synth --map` in a traceback
    assert main(["bench", "synth", "--map", str(tmp_path / "none.osm"), "--frames", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lanenav bench synth: error: ") and "none.osm" in err
    assert len(err.strip().splitlines()) == 1


def test_bench_service__missing_image_is_refused_before_the_model_loads(
    capsys, tmp_path, monkeypatch
):
    # regression: a wrong --image was reported only after the map and the model had loaded
    import service.inference

    def no_model(*a, **k):
        raise AssertionError("the model was loaded before --image was checked")

    monkeypatch.setattr(service.inference, "load_predictor", no_model)
    assert main(["bench", "service", "--image", str(tmp_path / "none.jpg")]) == 2
    err = capsys.readouterr().err
    assert "cannot read the image" in err and "none.jpg" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("value", "said"),
    [
        ("2", "bad --spinning"),
        ("1,1", "bad --spinning"),
        ("yes", "bad --spinning"),
        ("1,0", "needs --profile"),
    ],  # fmt: skip
)
def test_bench_service__bad_spinning_is_one_line_before_anything_loads(
    capsys, monkeypatch, value, said
):
    import service.inference

    def no_model(*a, **k):
        raise AssertionError("the model was loaded before --spinning was checked")

    monkeypatch.setattr(service.inference, "load_predictor", no_model)
    assert main(["bench", "service", "--spinning", value]) == 2
    err = capsys.readouterr().err
    assert said in err and len(err.strip().splitlines()) == 1
