"""API-key authentication (``LANENAV_API_KEYS``): header only, constant-time comparison.

Keys are read from ``Authorization: Bearer <key>`` or ``X-API-Key``, never from the
query string (URLs end up in logs and browser histories; the access log redacts such
parameters anyway, ``service.http.middleware.redact_query``). A 401 carries
``WWW-Authenticate: Bearer`` (RFC 6750), as HTTP requires of a 401.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Header, Request

from service.errors import Unauthorized
from service.http.state import get_state

#: The challenge of every 401 (RFC 7235 section 3.1, RFC 6750 section 3).
CHALLENGE = {"WWW-Authenticate": 'Bearer realm="lanenav"'}


async def require_api_key(
    request: Request,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> None:
    """With API keys configured: the request must carry one of them.

    ``async`` on purpose: FastAPI runs a plain ``def`` dependency in a worker thread, a
    thread hop per request for a comparison of a few bytes.
    """
    keys = (await get_state(request)).api_keys
    if not keys:
        return
    offered = x_api_key
    if authorization and authorization[:7].lower() == "bearer ":
        offered = authorization[7:].strip()
    if not offered:
        raise Unauthorized(
            "missing API key: send 'Authorization: Bearer <key>' or 'X-API-Key'",
            headers=CHALLENGE,
        )
    if not any(hmac.compare_digest(offered.encode(), k.encode()) for k in keys):
        raise Unauthorized(
            "unknown API key",
            headers={"WWW-Authenticate": 'Bearer realm="lanenav", error="invalid_token"'},
        )


AuthDep = Depends(require_api_key)
