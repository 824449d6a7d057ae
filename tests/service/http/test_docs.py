"""``GET /docs`` works offline: the Swagger UI assets come from the package, not a CDN."""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import threading
import time

import pytest

from tests.service.conftest import make_client


def test_docs__page_and_assets_come_from_the_service(predictor, hdmap):
    with make_client(predictor, hdmap) as c:
        page = c.get("/docs")
        assert page.status_code == 200
        html = page.text
        assert "/docs/assets/swagger-ui-bundle.js" in html and "/docs/assets/swagger-ui.css" in html
        # nothing the page loads lives elsewhere
        assert re.findall(r"""(?:src|href)=["'](https?:)?//""", html) == []
        js = c.get("/docs/assets/swagger-ui-bundle.js")
        assert js.status_code == 200 and "javascript" in js.headers["content-type"]
        assert len(js.content) > 500_000
        assert c.get("/docs/assets/swagger-ui.css").status_code == 200
        assert c.get("/redoc").status_code == 404  # no page that would need a CDN
        assert "/docs" not in c.get("/openapi.json").json()["paths"]


def _chromium() -> str | None:
    for name in ("chromium-headless-shell", "chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.mark.slow
def test_docs__renders_the_localize_form_in_a_headless_browser_without_network(predictor, hdmap):
    import uvicorn

    from service.http.app import create_app
    from service.settings import Settings

    browser = _chromium()
    if browser is None:
        pytest.skip("no headless Chromium (apt-get install chromium-headless-shell)")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app = create_app(
        Settings(model_threads=1, secret="test-secret-of-enough-length"),
        predictor=predictor,
        hdmap=hdmap,
    )
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.1)
        # every host but this one resolves to nothing: a CDN request would fail
        dom = subprocess.run(
            [
                browser,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
                "--virtual-time-budget=15000",
                "--dump-dom",
                f"http://127.0.0.1:{port}/docs",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        ).stdout
    finally:
        server.should_exit = True
        thread.join(10)
    # Swagger UI rendered the operations of the spec, the POST /localize form among them
    assert "swagger-ui" in dom and "opblock-post" in dom
    assert re.search(r'data-path="/localize"|>/localize<', dom), dom[:2000]
    assert "Failed to load API definition" not in dom
