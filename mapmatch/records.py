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

_SETTERS: dict[type, dict[str, Any]] = {}


def _setters(cls: type) -> dict[str, Any]:
    """Each field's slot setter, in field order."""
    setters = _SETTERS.get(cls)
    if setters is None:
        if not dataclasses.is_dataclass(cls) or "__slots__" not in cls.__dict__:
            raise TypeError(f"{cls.__name__} is not a slots dataclass")
        if hasattr(cls, "__post_init__"):
            raise TypeError(f"{cls.__name__} has a __post_init__: build it with its constructor")
        setters = {f.name: getattr(cls, f.name).__set__ for f in dataclasses.fields(cls)}
        _SETTERS[cls] = setters
    return setters


def from_columns(cls: type, n: int, columns: dict[str, Sequence[Any]], **constants: Any) -> list:
    """``n`` instances of ``cls``: field ``f`` of instance ``i`` is ``columns[f][i]`` or,
    for the fields in ``constants``, the same value for all. Every field must be given."""
    setters = _setters(cls)
    if columns.keys() | constants.keys() != setters.keys() or columns.keys() & constants.keys():
        given = sorted(columns.keys() | constants.keys())
        raise TypeError(f"{cls.__name__}: fields {sorted(setters)}, got {given}")
    for name, col in columns.items():
        if len(col) != n:
            raise ValueError(f"{cls.__name__}.{name}: {len(col)} values for {n} instances")
    objs = list(map(object.__new__, itertools.repeat(cls, n)))
    if n <= 4:  # a fix or two (the map stage): the per-field map costs more than a loop
        for i, obj in enumerate(objs):
            for name, setter in setters.items():
                col = columns.get(name)
                setter(obj, constants[name] if col is None else col[i])
        return objs
    for name, setter in setters.items():
        col = columns.get(name)
        deque(map(setter, objs, itertools.repeat(constants[name], n) if col is None else col), 0)
    return objs
