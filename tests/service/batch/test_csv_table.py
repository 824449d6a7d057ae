"""``read_table`` equals the csv module's reading, row by row: the same header, rows, line
numbers and errors, on the files the split reader takes and on those it leaves to the csv
module (quotes, CR, NUL, over-long lines, bad UTF-8, too many rows)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from service.batch import csv_table
from service.batch import track_formats as tf
from service.batch.errors import TrackError
from tests.service.batch.test_track_csv_bulk import LIMITS
from tests.service.batch.test_track_csv_bulk import _csv_rows as reference_csv_rows

# the reference reading is the verbatim d4cc4cc reader the track tests keep; its row
# limit is set low so that "too many rows" is reached on small files
OPT = tf.ReadOptions("wgs84", None, None, replace(LIMITS, max_fixes=50))


def _check_rows(path: Path, count: int) -> None:
    OPT.check_count(path, count, "rows")


def _reference(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The csv module's reading, as ``track_formats._csv_rows`` of commit d4cc4cc did it."""
    return reference_csv_rows(path, OPT)


def _assert_same(path: Path) -> csv_table.CsvTable | None:
    try:
        header, rows = _reference(path)
    except TrackError as e:
        with pytest.raises(TrackError) as got:
            csv_table.read_table(path, lambda n: _check_rows(path, n))
        assert str(got.value) == str(e)
        return None
    table = csv_table.read_table(path, lambda n: _check_rows(path, n))
    assert table.header == header
    assert table.line_no == [k for k, _ in rows]
    assert len(table.columns) == len(header)
    for i, column in enumerate(table.columns):
        assert column == [v[i] if i < len(v) else None for _, v in rows]
    return table


_CELLS = ["1", "2.5", "", " ", "  x ", "a b", "\t", "\u00a0", "\u2028", "\x1c", "é", "🚗"]
_ODD = ['"', '"q,uoted"', "\r", "\x00", "a\rb", '""']


_ASCII_CELLS = [c for c in _CELLS if c.isascii()] + ["+1", "-2", ",", "\x1f", "\x0b"]


def _random_text(rng: np.random.Generator, odd: float, ascii_only: bool = False) -> str:
    width = int(rng.integers(1, 6))
    lines = [",".join(f"h{i}" for i in range(width))]
    cells = _ASCII_CELLS if ascii_only else _CELLS
    for _ in range(int(rng.integers(0, 60))):
        w = width if rng.random() < 0.8 else int(rng.integers(0, width + 3))
        pool = _ODD + cells if rng.random() < odd else cells
        lines.append(",".join(pool[int(rng.integers(len(pool)))] for _ in range(w)))
    end = ["\n", "\r\n", ""][int(rng.integers(3))] if rng.random() < odd else "\n"
    return end.join(lines) + ("\n" if rng.random() < 0.7 else "")


@pytest.mark.parametrize("block", [7, 64, 1 << 22])
@pytest.mark.parametrize("odd", [0.0, 0.1, 0.5])
def test_read_table__equals_the_csv_module(tmp_path: Path, monkeypatch, odd, block) -> None:
    # small blocks put lines across block boundaries
    monkeypatch.setattr(csv_table, "_BLOCK_CHARS", block)
    rng = np.random.default_rng(int(odd * 10) + block)
    split = 0
    for k in range(150):
        p = tmp_path / f"t{k}.csv"
        text = _random_text(rng, odd, ascii_only=k % 2 == 0)
        p.write_bytes((b"\xef\xbb\xbf" if k % 7 == 0 else b"") + text.encode())
        _assert_same(p)
        split += csv_table._split_table(p, lambda n: None) is not None
    if odd == 0.0:
        assert split == 150  # all read by str.split


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\n",
        b"\nlat,lon\n1,2\n",
        b"lat,lon",
        b"lat,lon\n1,2",
        b"lat,lon\n\n,,\n  ,\t\n1,2\n",
        b"lat,lon\n1,2\n" * 60,  # too many rows
        b"lat,lon\n1,2\n" * 30 + b'"3",4\n' + b"1,2\n" * 30,  # too many, past a quote
        b"lat,lon\n1,2\n" + b"3," + b"9" * 200_000 + b"\n",  # a field over the csv limit
        b"lat,lon\n1,2\n3,4\x00\n",
        b"lat,lon\n1,2\n\xff\xfe,4\n",
        b"lat,lon\r\n1,2\r\n",
        b"lat,lon\r1,2\r",
        b'lat,lon\n"1\n2",3\n4,5\n',  # a quoted line break: records are not lines
        b"\xef\xbb\xbflat,lon\n1,2\n",
        b"lat\xe2\x80\xa8x,lon\n1\xe2\x80\xa82,3\n",  # U+2028 is no line end for csv
        b"lat,lon\n" + b"1," * 70_000 + b"\n",  # a long line of short fields
    ],
)
def test_read_table__equals_the_csv_module_on_edge_files(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "edge.csv"
    p.write_bytes(data)
    _assert_same(p)


def test_read_table__missing_file_is_a_track_error(tmp_path: Path) -> None:
    p = tmp_path / "nothing.csv"
    with pytest.raises(TrackError, match="cannot read track"):
        csv_table.read_table(p, lambda n: None)
