"""Shared fixtures for mapmatch tests: paths to ../shared data, tiny maps built in code."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
MAPS = SHARED / "data" / "maps" / "lanelet2"
MAPPING_EXAMPLE = MAPS / "fzi_lanelet2" / "mapping_example.osm"


def need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"{path} not available (../shared absent)")
    return path


@pytest.fixture(scope="session")
def example_map():
    from mapmatch import HDMap

    return HDMap.load(need(MAPPING_EXAMPLE))
