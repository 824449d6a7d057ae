"""``lanenav openapi``: write the app's OpenAPI document (deterministic JSON).

Sorted keys, two-space indent and a trailing newline, so that ``openapi/openapi.json``
only changes when the app does; ``tests/service/test_openapi.py`` fails on drift.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=None, help="file to write (default: standard output)"
    )


def openapi_text() -> str:
    """The document as committed: built from the app without loading model or map."""
    from service.http.app import create_app
    from service.settings import Settings

    # Defaults only, so that LANENAV_* in the caller's environment cannot change the file.
    app = create_app(Settings.model_construct())
    return json.dumps(app.openapi(), sort_keys=True, indent=2, ensure_ascii=False) + "\n"


def run(args: argparse.Namespace) -> int:
    text = openapi_text()
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    except OSError as e:
        raise CommandError(f"cannot write {args.out}: {e.strerror or e}") from e
    print(f"wrote {args.out}")
    return 0
