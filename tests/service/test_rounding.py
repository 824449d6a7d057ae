"""``service.rounding``: decimals per quantity, floats stay floats, edge values pass."""

from __future__ import annotations

import json
import math

import pytest

from service import rounding


def test_rounding__coordinate_keeps_1e7_degrees():
    assert rounding.coordinate_deg(50.937481234567891) == 50.9374812
    assert rounding.coordinate_deg(-6.96186049) == -6.9618605
    # 1e-7 deg of latitude is about 1.1 cm: the rounding moves a point by at most 0.56 cm
    err_m = abs(rounding.coordinate_deg(50.93748125) - 50.93748125) * 111_320
    assert err_m <= 0.0056


def test_rounding__metres_to_millimetres_and_heading_to_hundredths():
    assert rounding.metres(-1.23456789) == -1.235
    assert rounding.metres(0.0004) == 0.0
    assert rounding.heading_deg(359.987654) == 359.99


def test_rounding__probabilities_four_decimals_and_still_floats():
    p = rounding.probabilities([0.123456, 0.876544, 1e-9])
    assert p == [0.1235, 0.8765, 0.0]
    assert all(type(x) is float for x in p)
    assert sum(p) == pytest.approx(1.0, abs=1e-12)
    assert rounding.probability(0.99995) == 1.0  # half-to-even edge still inside [0, 1]


def test_rounding__no_negative_zero_and_none_nan_pass_through():
    assert json.dumps(rounding.metres(-0.0001)) == "0.0"
    assert rounding.metres(None) is None
    assert math.isnan(rounding.probability(float("nan")))
    assert rounding.metres(float("inf")) == float("inf")


def test_rounding__image_line_rounds_normal_and_offset_separately():
    a, b, c = rounding.image_line((0.0123456789, 0.99992378, -361.23456))
    assert (a, b, c) == (0.012346, 0.999924, -361.23)
    assert rounding.pixels([640.0049, 359.996]) == [640.0, 360.0]


def test_rounding__json_is_short():
    text = json.dumps([rounding.coordinate_deg(50.93748000000001), rounding.probability(1 / 3)])
    assert text == "[50.93748, 0.3333]"


def test_rounding__score_json_rounds_metres_and_shares():
    from service.commands.score import _rounded

    out = _rounded({"fixes": 49, "lane_accuracy_frame": 0.9795918367346939,
                    "lateral_rmse_hmm_m": 0.012690601321787775})  # fmt: skip
    assert out == {"fixes": 49, "lane_accuracy_frame": 0.9796, "lateral_rmse_hmm_m": 0.013}


def test_rounding__probability_vector_keeps_its_sum():
    # each entry rounded alone: 0.3333 * 3 = 0.9999; as a whole the leftover unit goes to one
    p = rounding.probabilities([1 / 3, 1 / 3, 1 / 3])
    assert sorted(p) == [0.3333, 0.3333, 0.3334] and sum(p) == pytest.approx(1.0, abs=1e-12)
    rng_like = [0.123449, 0.123449, 0.123449, 0.629653]
    q = rounding.probabilities(rng_like)
    assert sum(q) == pytest.approx(1.0, abs=1e-12)
    assert all(abs(a - b) < 1e-4 for a, b in zip(q, rng_like, strict=True))
    assert rounding.probabilities([]) == []
