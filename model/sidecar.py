"""Files stored beside a weights file and fitted for exactly those weights (the
calibration, the domain check): ``<weights><suffix>``, JSON, carrying the SHA-256 of the
weights they were fitted for, so that a sidecar of other weights is never applied.

One place for the storage rules both sidecars follow: an atomic write, a missing or
unreadable sidecar means "none", and one of other weights is ignored with a warning that
names the command refitting it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def sidecar_path(weights: str | os.PathLike, suffix: str) -> Path:
    p = Path(weights)
    return p.with_name(p.name + suffix)


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_sidecar(
    weights: str | os.PathLike, suffix: str, data: dict[str, Any], indent: int | None = None
) -> Path:
    """Write ``data`` plus the weights' SHA-256 and file name beside ``weights``."""
    out = sidecar_path(weights, suffix)
    d = {**data, "weights_sha256": file_sha256(weights), "weights_file": Path(weights).name}
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(d, indent=indent, sort_keys=True) + "\n")
    os.replace(tmp, out)
    return out


def read_sidecar(
    weights: str | os.PathLike, suffix: str, parse, without: str, refit: str
) -> Any | None:
    """``parse(dict)`` of the sidecar of ``weights``, or None when there is none, it does
    not parse, or it was fitted for other weights. ``without`` says what the predictor
    then does without it, ``refit`` the command that fits it (both for the warning)."""
    path = sidecar_path(weights, suffix)
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
        value = parse(d)
    except (OSError, ValueError, KeyError, TypeError) as e:
        log.warning("%s ignored (%s): %s", path, e, without)
        return None
    if d.get("weights_sha256") != file_sha256(weights):
        log.warning(
            "%s was fitted for other weights: %s until `%s --weights %s` is run",
            path,
            without,
            refit,
            weights,
        )
        return None
    return value


__all__ = ["file_sha256", "read_sidecar", "sidecar_path", "write_sidecar"]
