"""Many values of a frozen dataclass at once, from columns of field values.

A batch match or snap of a long track returns one ``RoadMatch`` or ``SnappedPosition`` per
fix. Their generated ``__init__`` sets each field through ``object.__setattr__`` from
Python, field by field, with the keywords parsed on every call: about as much time per
fix as all the numpy work of the match. :func:`from_columns` makes the instances with
``object.__new__`` and sets each field over all of them through the slot's own
descriptor, driven by ``map`` (the loop runs in C). The values are exactly those the
constructor would make: it is only for ``slots=True`` dataclasses without
``__post_init__`` (there is nothing the constructor would check or derive), and it
refuses any other class or a missing or unknown field.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections import deque
from collections.abc import Sequence
from typing import Any

_FIELDS: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    names = _FIELDS.get(cls)
    if names is None:
        if not dataclasses.is_dataclass(cls) or "__slots__" not in cls.__dict__:
            raise TypeError(f"{cls.__name__} is not a slots dataclass")
        if hasattr(cls, "__post_init__"):
            raise TypeError(f"{cls.__name__} has a __post_init__: build it with its constructor")
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls))
    return names


def from_columns(cls: type, n: int, columns: dict[str, Sequence[Any]], **constants: Any) -> list:
    """``n`` instances of ``cls``: field ``f`` of instance ``i`` is ``columns[f][i]`` or,
    for the fields in ``constants``, the same value for all. Every field must be given."""
    names = _field_names(cls)
    given = set(columns) | set(constants)
    if given != set(names) or set(columns) & set(constants):
        raise TypeError(f"{cls.__name__}: fields {sorted(names)}, got {sorted(given)}")
    objs = list(map(object.__new__, itertools.repeat(cls, n)))
    for name in names:
        setter = getattr(cls, name).__set__
        col = columns[name] if name in columns else itertools.repeat(constants[name], n)
        if name in columns and len(col) != n:
            raise ValueError(f"{cls.__name__}.{name}: {len(col)} values for {n} instances")
        deque(map(setter, objs, col), maxlen=0)
    return objs
