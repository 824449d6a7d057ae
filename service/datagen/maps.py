"""Which HD maps train and which only evaluate: the data engine's map catalogue.

* :data:`MAPS_ROOT`: where the third-party maps are; map names are paths relative to it.
* :data:`RESERVED_FOR_EVAL` / :data:`EVAL_MAPS`: the maps reserved for evaluation
  (DESIGN.md names them), never used for training.
* :data:`TRAINING_MAPS` (:func:`training_maps`): every other map, without copies of a
  reserved map or of each other.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections import Counter
from pathlib import Path

log = logging.getLogger(__name__)

#: Root of the third-party maps (``../shared/data/maps`` beside the repository);
#: ``LANENAV_MAPS_DIR`` points elsewhere. Map names are paths relative to it.
MAPS_ROOT = Path(
    os.environ.get("LANENAV_MAPS_DIR")
    or Path(__file__).resolve().parents[2].parent / "shared" / "data" / "maps"
)

#: (folder under MAPS_ROOT, file pattern) of the maps that may train. OpenDRIVE
#: (``("opendrive", "*.xodr")``) joins once ``mapmatch`` loads it (``mapmatch.load_map``).
TRAINING_MAP_GLOBS: tuple[tuple[str, str], ...] = (("lanelet2", "*.osm"),)

#: Reserved for evaluation: NEVER use these maps (or byte-identical copies of them) for
#: training, or the held-out map scenes measure memorised roads. DESIGN.md names them.
#: ``DR_LaneChange_ET0`` and ``ET1`` are one file under two names.
RESERVED_FOR_EVAL: tuple[str, ...] = (
    "lanelet2/fzi_lanelet2/mapping_example.osm",
    "lanelet2/interaction/maps/DR_LaneChange_ET0.osm",
    "lanelet2/interaction/maps/DR_LaneChange_ET1.osm",
)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def map_name(path: str | os.PathLike, root: Path | None = None) -> str:
    """A map's name: its path relative to ``root`` (default :data:`MAPS_ROOT`), else its
    file name."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path(root or MAPS_ROOT).resolve()).as_posix()
    except ValueError:
        return p.name


def eval_maps(root: Path | None = None) -> tuple[Path, ...]:
    """The reserved evaluation maps that exist under ``root``."""
    root = Path(root or MAPS_ROOT)
    return tuple(root / n for n in RESERVED_FOR_EVAL if (root / n).is_file())


def training_maps(root: Path | None = None) -> tuple[Path, ...]:
    """Every map matching :data:`TRAINING_MAP_GLOBS` under ``root`` except the reserved
    evaluation maps, by name and by content (a renamed copy is still held out), and
    only the first of byte-identical files (INTERACTION ships ``DR_Merging_TR0`` and
    ``TR1`` as one file; two copies would weigh that road twice). Sorted, so that a seed
    gives the same bank on every machine. Empty when ``root`` is absent."""
    root = Path(root or MAPS_ROOT)
    reserved = eval_maps(root)
    found = [
        p
        for folder, pattern in TRAINING_MAP_GLOBS
        for p in sorted((root / folder).rglob(pattern))
        if p.is_file() and map_name(p, root) not in RESERVED_FOR_EVAL
    ]
    # Only files of equal size can be equal: hash just those.
    sizes = Counter(p.stat().st_size for p in (*reserved, *found))

    def content(p: Path) -> str:
        size = p.stat().st_size
        return file_sha256(p) if sizes[size] > 1 else f"size:{size}"

    seen = {content(p): "reserved" for p in reserved}
    out = []
    for p in found:
        h = content(p)
        if seen.get(h) == "reserved":
            log.warning("%s is a copy of a reserved evaluation map; not for training", p)
        elif h in seen:
            log.info("%s is a copy of %s; using that one", p, seen[h])
        else:
            seen[h] = map_name(p, root)
            out.append(p)
    return tuple(out)


# Reserved for evaluation, never for training: EVAL_MAPS (RESERVED_FOR_EVAL above).
# Everything else under the lanelet2 folder trains: TRAINING_MAPS (training_maps()).
# Both are read from disk on first use, not at import (the data engine and the command
# line import this module): see __getattr__.
EVAL_MAPS: tuple[Path, ...]
TRAINING_MAPS: tuple[Path, ...]
_MAP_LISTS: dict[str, tuple[Path, ...]] = {}


def __getattr__(name: str) -> tuple[Path, ...]:
    if name in ("EVAL_MAPS", "TRAINING_MAPS"):
        if name not in _MAP_LISTS:
            _MAP_LISTS[name] = eval_maps() if name == "EVAL_MAPS" else training_maps()
        return _MAP_LISTS[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
