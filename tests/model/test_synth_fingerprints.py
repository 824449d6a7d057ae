"""The renderer's output does not change silently (see ``synth_fingerprint.py``).

A failure here means rendered training data changed: labels (left, right, lane count,
vanishing point, horizon, intrinsics), dense lane maps, pixels, or how much of the random
stream a frame uses. A speed-up must keep every digest; a deliberate data change
regenerates the file and says why, with a controlled training comparison.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.model.synth_fingerprint import fingerprints

GOLDEN = Path(__file__).parent / "data" / "synth_fingerprints.json"


@pytest.fixture(scope="module")
def digests() -> dict:
    return fingerprints()


def test_fingerprints__same_frames_as_the_golden_set(digests):
    golden = json.loads(GOLDEN.read_text())
    assert digests.keys() == golden.keys()
    for kind in ("labels", "lane_map", "image"):
        changed = sorted(k for k in golden if golden[k].get(kind) != digests[k].get(kind))
        assert not changed, f"{kind} changed in {len(changed)} frames: {changed[:6]}"


def test_fingerprints__same_seed_same_digests(digests):
    assert fingerprints() == digests
