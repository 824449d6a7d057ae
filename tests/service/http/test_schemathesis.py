"""A short schemathesis run against the live app (slow suite): ``lanenav serve`` on
127.0.0.1, requests generated from the checked-in contract ``openapi/openapi.json``, and
each answer checked against it (no 5xx but the documented 503, statuses, content types
and bodies as the contract says)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from tests.service.conftest import stop_server, wait_ready

schemathesis = pytest.importorskip("schemathesis")
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[3]
schema = schemathesis.openapi.from_path(ROOT / "openapi" / "openapi.json")


@pytest.fixture(scope="module")
def live_base(checkpoint_path, map_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "LANENAV_SECRET": "schemathesis-secret-0123456789",
           "LANENAV_MODEL_THREADS": "1", "LANENAV_REQUEST_TIMEOUT_S": "120"}  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port),
         "--map", str(map_path), "--weights", str(checkpoint_path)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, base)
        yield base
    finally:
        stop_server(proc, 20)


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_schemathesis__the_live_app_keeps_its_contract(case, live_base) -> None:
    case.call_and_validate(
        base_url=live_base,
        checks=[
            not_a_server_error,
            status_code_conformance,
            content_type_conformance,
            response_schema_conformance,
        ],
    )
