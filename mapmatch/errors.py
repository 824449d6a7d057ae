"""Exceptions of the ``mapmatch`` package (one base, a shallow tree)."""

from __future__ import annotations


class MapMatchError(Exception):
    """Base of every error raised by ``mapmatch``."""


class MapLoadError(MapMatchError):
    """A map file could not be loaded.

    ``problems`` lists every problem found in the file (not only the first one), each as a
    one-line string naming the offending element, e.g. ``"lanelet 42: left way 17 missing"``.
    """

    def __init__(self, problems: list[str] | str, path: str | None = None) -> None:
        if isinstance(problems, str):
            problems = [problems]
        self.problems: list[str] = list(problems)
        self.path = path
        head = f"{path}: " if path else ""
        if len(self.problems) == 1:
            msg = head + self.problems[0]
        else:
            msg = head + f"{len(self.problems)} problems: " + "; ".join(self.problems[:20])
            if len(self.problems) > 20:
                msg += f"; ... ({len(self.problems) - 20} more)"
        super().__init__(msg)
