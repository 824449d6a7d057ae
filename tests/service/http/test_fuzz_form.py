"""Property-based fuzz of ``POST /localize``'s form (Hypothesis) against the real app:
whatever the fields, the file and the multipart bytes, the answer is never a 500, and
every non-2xx answer carries the error envelope."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.service.conftest import encode, make_client, offset_deg, road_frame

FUZZ = settings(
    max_examples=80,
    deadline=None,  # a request may run the model; the app's own deadline bounds it
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
LAT, LON = offset_deg(0.4, 150.0)
JPEG = encode(road_frame(0), ".jpg")
PNG = encode(road_frame(1), ".png")
FIELDS = ("lat", "lon", "heading", "accuracy", "timestamp", "target_lane", "maneuver", "track")

_value = st.one_of(
    st.text(max_size=40),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.sampled_from(["", "nan", "-0", "1e400", "straight", "t2.x.y", str(LAT), str(LON)]),
)


def _mutate(data: bytes, edits: list[tuple[int, int, int]]) -> bytes:
    """Overwrite, insert or delete bytes at positions taken modulo the length."""
    b = bytearray(data)
    for kind, pos, value in edits:
        if not b:
            break
        i = pos % len(b)
        if kind == 0:
            b[i] = value
        elif kind == 1:
            b.insert(i, value)
        else:
            del b[i : i + 1 + value % 64]
    return bytes(b)


_edits = st.lists(
    st.tuples(st.integers(0, 2), st.integers(0, 2**31), st.integers(0, 255)), max_size=6
)
_image = st.one_of(
    st.binary(max_size=2000),
    st.sampled_from([JPEG, PNG, b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"]),
    st.tuples(st.sampled_from([JPEG, PNG]), _edits).map(lambda t: _mutate(*t)),
    st.tuples(st.sampled_from([JPEG, PNG]), st.floats(0.0, 1.0)).map(
        lambda t: t[0][: int(len(t[0]) * t[1])]
    ),
)


@pytest.fixture(scope="module")
def fuzz_client(predictor, hdmap):
    with make_client(predictor, hdmap) as c:
        yield c


def _check(r) -> None:
    assert r.status_code != 500 and r.status_code < 600, r.text[:500]
    body = r.json()
    if r.status_code >= 400:
        assert set(body) == {"error"} and body["error"]["code"] and body["error"]["message"]
    else:
        assert r.status_code == 200 and "lane" in body


@FUZZ
@given(
    fields=st.dictionaries(st.sampled_from(FIELDS), _value, max_size=8),
    keep_fix=st.booleans(),
    image=st.one_of(st.none(), _image),
    filename=st.text(max_size=30),
    ctype=st.sampled_from(["image/jpeg", "image/png", "text/plain", "", "application/x"]),
)
def test_fuzz__localize_form_fields_and_file(
    fuzz_client, fields, keep_fix, image, filename, ctype
) -> None:
    data = ({"lat": str(LAT), "lon": str(LON)} if keep_fix else {}) | fields
    files = {"image": (filename or "f", image, ctype)} if image is not None else None
    _check(fuzz_client.post("/localize", data=data, files=files))


def _valid_body() -> tuple[bytes, str]:
    boundary = "fuzzboundary7"
    parts = [('name="lat"', str(LAT).encode()), ('name="lon"', str(LON).encode()),
             ('name="image"; filename="f.jpg"\r\nContent-Type: image/jpeg', JPEG)]  # fmt: skip
    body = b"".join(
        f"--{boundary}\r\nContent-Disposition: form-data; {h}\r\n\r\n".encode() + v + b"\r\n"
        for h, v in parts
    )
    return body + f"--{boundary}--\r\n".encode(), f"multipart/form-data; boundary={boundary}"


BODY, CTYPE = _valid_body()


@FUZZ
@given(
    edits=_edits.filter(bool),
    ctype=st.sampled_from([CTYPE, CTYPE.split(";")[0], "application/x-www-form-urlencoded"]),
)
def test_fuzz__localize_raw_multipart_bytes(fuzz_client, edits, ctype) -> None:
    body = _mutate(BODY, edits)
    _check(fuzz_client.post("/localize", content=body, headers={"content-type": ctype}))
