"""The interactive API page ``GET /docs``, served from files installed with the package.

FastAPI's own ``/docs`` loads Swagger UI from a CDN, so without internet it is a blank
page. Here the page is FastAPI's (``get_swagger_ui_html``) with its assets pointed at the
vendored copy in ``static/swagger-ui/`` (Swagger UI 5, Apache-2.0; see its README), mounted
at :data:`ASSETS_URL`. There is no ReDoc page: it has no offline bundle here.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

SWAGGER_UI_VERSION = "5.32.0"
ASSETS_DIR = Path(__file__).resolve().parent / "static" / "swagger-ui"
ASSETS_URL = "/docs/assets"
DOCS_URL = "/docs"


def install_docs(app: FastAPI) -> None:
    """Add ``GET /docs`` (Swagger UI of ``app.openapi_url``) and its assets to ``app``;
    the app must be built with ``docs_url=None`` so that FastAPI's CDN page is not."""
    if not (ASSETS_DIR / "swagger-ui-bundle.js").is_file():  # a broken install
        raise RuntimeError(f"the Swagger UI assets are missing from {ASSETS_DIR}")
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS_DIR), name="swagger-ui")

    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} - API",
            swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS_URL}/favicon-32x32.png",
        )

    app.add_api_route(DOCS_URL, docs, methods=["GET"], include_in_schema=False)
