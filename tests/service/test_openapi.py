"""The committed OpenAPI document matches the app, and a bounded schemathesis fuzz run of
it (in-process ASGI, no network) finds no 5xx."""

from __future__ import annotations

from pathlib import Path

import hypothesis
import pytest
import schemathesis
from hypothesis import HealthCheck

from service.commands.openapi import openapi_text

ROOT = Path(__file__).resolve().parents[2]


def test_openapi__committed_file_matches_the_app():
    committed = (ROOT / "openapi" / "openapi.json").read_text(encoding="utf-8")
    assert committed == openapi_text(), (
        "openapi/openapi.json is stale: run `lanenav openapi --out openapi/openapi.json`"
    )


def test_openapi__is_deterministic():
    assert openapi_text() == openapi_text()


@pytest.fixture(scope="module")
def fuzz_schema(predictor, hdmap):
    from service.http.app import create_app
    from service.settings import Settings

    app = create_app(
        Settings(workers=2, queue_size=64, secret="fuzz-secret-of-enough-length"),
        predictor=predictor,
        hdmap=hdmap,
    )
    return schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.mark.parametrize("mode", ["positive", "negative"])
def test_openapi__fuzz_finds_no_server_error(fuzz_schema, mode):
    """Every operation, schema-valid (positive) and schema-violating (negative) inputs."""
    from schemathesis import GenerationMode

    generation_mode = GenerationMode.POSITIVE if mode == "positive" else GenerationMode.NEGATIVE
    operations = [r.ok() for r in fuzz_schema.get_all_operations()]
    assert {op.path for op in operations} >= {"/localize", "/v1/info", "/healthz"}
    seen: dict[int, int] = {}
    for op in operations:
        if mode == "negative" and op.path != "/localize":
            continue  # nothing to violate: the other operations take no input
        # /localize gets the bulk of the budget; the GET endpoints have no inputs
        budget = 50 if op.path == "/localize" else 5

        @hypothesis.given(case=op.as_strategy(generation_mode=generation_mode))
        @hypothesis.settings(
            max_examples=budget,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        def check(case) -> None:
            response = case.call()
            seen[response.status_code] = seen.get(response.status_code, 0) + 1
            assert response.status_code < 500, (case.method, case.path, response.text)
            if response.status_code >= 400 and case.path != "/readyz":
                body = response.json()
                assert set(body) == {"error"} and set(body["error"]) == {"code", "message"}

        check()
    assert sum(seen.values()) > 20
