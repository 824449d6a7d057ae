"""The multipart-free request: ``POST /localize`` with the frame as the raw body.

A backend that already holds the JPEG or PNG bytes sends them as the body
(``Content-Type: image/jpeg`` or ``image/png``) and the fix as query parameters, the same
fields with the same limits as the form (:data:`service.http.form.FIELD_LIMITS`). No
multipart envelope is built or parsed, and the body reaches the decoder without being
copied by the app when it arrived in one ASGI message (uvicorn hands the app the bytes it
collected until the app asked; otherwise the pieces are joined once).

Two routes share the path and the method; the request's media type picks one
(:class:`ImageBodyRoute` matches only an ``image/*`` body, and is registered before the
form route, which takes everything else, as it always did). OpenAPI has one operation
per path and method, so :func:`install_openapi` merges the two into one: the form's
operation gains the image media types of the request body and the query parameters.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute, iter_route_contexts
from starlette.routing import Match
from starlette.types import Scope

from service.errors import UnsupportedMediaType

#: The media types of the multipart-free request.
IMAGE_TYPES = ("image/jpeg", "image/png")


def media_type(scope: Scope) -> str:
    """The request's ``Content-Type`` without its parameters, lower case ('' if none)."""
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            return value.decode("latin-1").split(";", 1)[0].strip().lower()
    return ""


class ImageBodyRoute(APIRoute):
    """A route that takes only requests with an ``image/*`` body (any other kind of body
    goes on to the next route of the same path)."""

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        match, child = super().matches(scope)
        if match is not Match.NONE and not media_type(scope).startswith("image/"):
            return Match.NONE, {}
        return match, child


async def read_image_body(request: Request) -> bytes:
    """The body of a multipart-free request; 415 for an image type other than JPEG/PNG,
    before a byte of it is read. (Whether the bytes are a JPEG or a PNG is decided by
    their magic bytes, in :func:`service.http.form.build_call`, as for a form's image.)"""
    kind = media_type(request.scope)
    if kind not in IMAGE_TYPES:
        raise UnsupportedMediaType(
            f"Content-Type {kind!r} is not accepted: send the frame as image/jpeg or "
            "image/png, or as the image part of multipart/form-data"
        )
    # not request.body(): it joins the chunks with the stream's closing b"", a copy of the
    # image even when it arrived in one piece
    chunks = [chunk async for chunk in request.stream() if chunk]
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)  # one copy at most


def _only(app: FastAPI, image_body: bool) -> list[Any]:
    # the app's routes flattened through its included routers
    return [
        r for r in iter_route_contexts(app.routes)
        if isinstance(r.original_route, ImageBodyRoute) == image_body
    ]  # fmt: skip


def merged_openapi(app: FastAPI) -> dict[str, Any]:
    """The app's OpenAPI document with each image-body operation merged into the form
    operation of the same path and method: its body's media types added to the request
    body, its query parameters added as optional (they are required with an image body
    only; the form carries the same fields in the body)."""
    # what FastAPI.openapi passes, the routes aside
    common = {
        "title": app.title,
        "version": app.version,
        "openapi_version": app.openapi_version,
        "summary": app.summary,
        "description": app.description,
        "tags": app.openapi_tags,
        "servers": app.servers,
        "separate_input_output_schemas": app.separate_input_output_schemas,
    }
    doc = get_openapi(routes=_only(app, False), **common)
    extra = get_openapi(routes=_only(app, True), **common)
    for path, ops in extra.get("paths", {}).items():
        for method, op in ops.items():
            target = doc["paths"][path][method]
            target["requestBody"]["content"].update(op["requestBody"]["content"])
            for param in op.get("parameters", []):
                if param["in"] != "query":
                    continue
                needed = ", required there" if param.get("required") else ""
                param = {**param, "required": False}
                param["description"] = (
                    f"{param.get('description', '')}: a query parameter of the request "
                    f"with an image/jpeg or image/png body{needed}; a multipart request "
                    "sends it as a form field"
                )
                target.setdefault("parameters", []).append(param)
            target["description"] = f"{target.get('description', '')}\n\n{op['description']}"
    schemas = extra.get("components", {}).get("schemas", {})
    doc.setdefault("components", {}).setdefault("schemas", {}).update(schemas)
    return doc


def install_openapi(app: FastAPI) -> None:
    """Serve :func:`merged_openapi` as the app's document (built once, on first use)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = merged_openapi(app)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
