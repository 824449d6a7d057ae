"""Service settings: environment variables with the ``LANENAV_`` prefix, then CLI flags.

``lanenav serve`` builds a :class:`Settings` from the environment and overrides the
fields its flags name; tests build one directly. Nothing here loads the model or the map:
that happens in the app's lifespan.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

#: Bundled Lanelet2 demo map (written by ``lanenav demo-map``, shipped as package data).
DEFAULT_MAP_PATH = Path(__file__).resolve().parent.parent / "mapmatch" / "data" / "demo_city.osm"


def default_workers() -> int:
    """Inference threads: one per core the process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    """Everything the service can be told; every field can come from ``LANENAV_<NAME>``.

    ``api_keys`` is a comma-separated list in the environment (``LANENAV_API_KEYS=k1,k2``);
    empty means the service is open. ``secret`` signs track tokens; when unset, a random
    per-process secret is drawn at start-up (tokens then do not survive a restart).
    """

    model_config = SettingsConfigDict(env_prefix="LANENAV_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    map_path: Path = DEFAULT_MAP_PATH
    #: None: the predictor's default weights (``model/weights/default.pt``).
    weights_path: Path | None = None
    backend: str = Field("torch", pattern="^(torch|onnx)$")
    #: None: the checkpoint's own decision threshold.
    threshold: float | None = Field(None, ge=0.0, le=1.0)

    #: Inference threads (model + decode + map run there, off the event loop).
    workers: int = Field(default_factory=default_workers, ge=1, le=256)
    #: Requests allowed to wait for a free worker; beyond that 503 at once.
    queue_size: int = Field(8, ge=0, le=10_000)
    #: Deadline of one request from admission to answer, seconds.
    request_timeout_s: float = Field(10.0, gt=0.0, le=600.0)
    #: Whole request body limit, bytes (multipart envelope included).
    max_body_bytes: int = Field(10 * 1024 * 1024, ge=1024)
    #: Seconds a client should wait before retrying after a 503.
    retry_after_s: int = Field(1, ge=0, le=3600)

    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)
    secret: str | None = None
    #: Track tokens older than this are ignored (with a warning).
    track_ttl_s: float = Field(30.0, gt=0.0)
    #: Lane-change time constant of the HMM: p_change(dt) = 1 - exp(-dt / tau).
    track_tau_s: float = Field(8.0, gt=0.0)

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: object) -> object:
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value
