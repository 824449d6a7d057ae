"""A CSV track file as a table of text columns, exactly as the csv module reads it.

The csv module makes a list per row, and a loop over those rows took 40 % of a
200 000-row ``read_track`` (docs/BENCHMARKS.md, "Reading a long track CSV"). But a stretch
of the file that holds nothing the csv module reads specially (no quote, no carriage
return, no NUL byte, no line longer than its field size limit) has one record per line
and one field per run of text between commas. Such a stretch is cut into columns by
``str.split``, in C: across the whole stretch where its rows all have one width, row by
row where they do not.

Every other file is read by the csv module itself, from the start: then the table and
every error (its text and the line it names) are the csv module's. That covers a quote,
a CR or a NUL anywhere, an over-long line, bytes that are not UTF-8, too many rows, and
an empty first line (the csv module reads that as a header with no columns).
"""

from __future__ import annotations

import csv
import re
from collections.abc import Callable
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path

from service.batch.errors import TrackError

#: Characters read at a time by the split reader: memory beyond the table stays at this.
_BLOCK_CHARS = 1 << 22
#: What the csv module reads other than as a field's text (the default dialect: quote
#: '"', no escape character, records ended by CR, LF or CRLF; NUL is an error).
_SPECIAL = ('"', "\r", "\x00")
#: Where a blank row (only commas and white space: ``\s`` is the set of ``str.isspace``)
#: may start after a line end: a comma or a white space, a line end included. (A search
#: for whole blank lines tries every position, ten times slower.)
_BLANK_START = re.compile(r"\n[\s,]")


@dataclass(frozen=True, slots=True)
class CsvTable:
    """``header``: the first record's fields. ``line_no``: the record number (the header
    is 1) of each non-blank row. ``columns``: one list per header field, the row's text
    of it, None where the row is shorter (fields beyond the header are not kept)."""

    header: list[str]
    line_no: list[int]
    columns: list[list[str | None]]

    def __len__(self) -> int:
        return len(self.line_no)

    def take(self, keep: list[int]) -> CsvTable:
        """The rows ``keep``, in that order."""
        return CsvTable(
            self.header,
            [self.line_no[k] for k in keep],
            [[c[k] for k in keep] for c in self.columns],
        )


def read_table(path: Path, check_rows: Callable[[int], None]) -> CsvTable:
    """The header and the non-blank rows (a row of only commas and white space is blank)
    of a UTF-8 CSV file (a BOM is dropped). Raises :class:`TrackError` naming the problem:
    an empty file, a record the csv module refuses (an over-long field, a NUL byte; the
    line is named), bytes that are not UTF-8. ``check_rows(count)`` raises where
    ``count`` non-blank rows are too many; the reader calls it as it goes, so that a file
    of too many rows stops early."""
    table = _split_table(path, check_rows)
    return table if table is not None else _csv_module_table(path, check_rows)


def _csv_module_table(path: Path, check_rows: Callable[[int], None]) -> CsvTable:
    """:func:`read_table` through the csv module, row by row."""
    line_nos: list[int] = []
    rows: list[list[str]] = []
    line_no = 1
    try:
        with path.open(encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            try:
                header = next(reader)
            except StopIteration:
                raise TrackError(
                    f"{path}: empty file, expected a header with timestamp, lat, lon"
                ) from None
            for line_no, values in enumerate(reader, start=2):
                if "".join(values).strip():  # any(x.strip() ...), in C
                    line_nos.append(line_no)
                    rows.append(values)
                    check_rows(len(rows))
    except csv.Error as e:  # a field over csv.field_size_limit(), a NUL byte
        raise TrackError(f"{path}: line {line_no + 1}: not readable as CSV ({e})") from e
    except (OSError, UnicodeDecodeError) as e:
        raise TrackError(f"{path}: cannot read track ({e})") from e
    columns: list[list[str | None]] = [[] for _ in header]
    _add_rows(columns, rows)
    return CsvTable(header, line_nos, columns)


def _add_rows(columns: list[list[str | None]], rows: list[list[str]]) -> None:
    """Append rows (lists of fields) to the columns."""
    widths = set(map(len, rows))
    if len(widths) == 1:  # the usual file: cut into columns in one go, in C
        by_column = list(zip(*rows, strict=True))
        for i, column in enumerate(columns):
            column.extend(by_column[i] if i < len(by_column) else repeat(None, len(rows)))
        return
    shortest = min(widths, default=0)
    for i, column in enumerate(columns):
        if i < shortest:  # every row has the field: no per-row length check
            column.extend([v[i] for v in rows])
        else:
            column.extend([v[i] if i < len(v) else None for v in rows])


def _split_table(path: Path, check_rows: Callable[[int], None]) -> CsvTable | None:
    """:func:`read_table` by ``str.split``, block by block; None where the csv module
    must read the file (see the module docstring). Raises :class:`TrackError` for a file
    that cannot be opened or read, as the csv module's reader does, and where
    ``check_rows`` does: the blocks read hold nothing the csv module could refuse, so it
    would have reached the same row."""
    limit = csv.field_size_limit()
    header: list[str] | None = None
    columns: list[list[str | None]] = []
    line_nos: list[int] = []
    line_no = 1  # of the first line of ``pending``
    pending = ""
    try:
        with path.open(encoding="utf-8-sig", newline="") as f:
            while True:
                block = f.read(_BLOCK_CHARS)
                text = pending + block
                if block:  # complete lines now, the last (partial) line with the next block
                    cut = text.rfind("\n")
                    if cut < 0:
                        if len(text) > limit:
                            return None
                        pending = text
                        continue
                    text, pending = text[:cut], text[cut + 1 :]
                elif not text:
                    break
                else:
                    pending = ""  # the last line, without a line end
                if any(c in text for c in _SPECIAL):  # one memchr each
                    return None
                lines = text.split("\n")
                if len(text) > limit and max(map(len, lines)) > limit:
                    return None
                if header is None:
                    if not lines[0]:  # the csv module reads this as no columns
                        return None
                    header = lines.pop(0).split(",")
                    columns = [[] for _ in header]
                    line_no = 2
                first = line_no
                line_no += len(lines)
                if _may_have_blank_line(text, lines):  # rows looked at one by one
                    keep = [k for k, ln in enumerate(lines) if ln.replace(",", "").strip()]
                    lines = [lines[k] for k in keep]
                    line_nos.extend(first + k for k in keep)
                else:
                    line_nos.extend(range(first, line_no))
                check_rows(len(line_nos))
                _add_lines(columns, lines)
                if not block:
                    break
    except UnicodeDecodeError:
        return None  # the csv module's reader names the place as it reads
    except OSError as e:
        raise TrackError(f"{path}: cannot read track ({e})") from e
    if header is None:
        return None
    return CsvTable(header, line_nos, columns)


def _may_have_blank_line(text: str, lines: list[str]) -> bool:
    """False only where no line of ``lines`` (``text`` is the header, if any, and these
    lines) is blank. In ASCII, white space and the comma sort at or before ","."""
    if text.isascii():
        return bool(lines) and min(lines)[:1] <= ","
    return (
        not text
        or text[0] == ","
        or text[0].isspace()
        or text.endswith("\n")
        or _BLANK_START.search(text) is not None
    )


def _add_lines(columns: list[list[str | None]], lines: list[str]) -> None:
    """Append lines of comma-separated fields (nothing quoted) to the columns."""
    if not lines:
        return
    commas = set(map(str.count, lines, repeat(",")))
    if len(commas) > 1:
        _add_rows(columns, [ln.split(",") for ln in lines])
        return
    width = commas.pop() + 1
    fields = ",".join(lines).split(",")  # row after row, ``width`` fields each
    for i, column in enumerate(columns):
        column.extend(fields[i::width] if i < width else repeat(None, len(lines)))
