"""Track columns: unknown ones named, missing ones with their aliases, checked before the
map loads; the input's time text kept (issue 20)."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.batch.errors import TrackError
from service.batch.tracks import read_track


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_read_csv__unknown_column_is_named_in_a_warning(tmp_path: Path) -> None:
    rows = ["time,Lat,Lon,Accuracy (m),vx,mood"]
    rows += [f"{i},{49.0 + i * 1e-4},8.4,3,1,ok" for i in range(3)]
    t = read_track(_write(tmp_path, "t.csv", "\n".join(rows)))
    unused = [w for w in t.warnings if "not used" in w]
    assert len(unused) == 1
    assert "'accuracy (m)' (rename it to accuracy?)" in unused[0] and "'mood'" in unused[0]
    assert "vx" not in unused[0]  # a known column that is deliberately not read
    assert t.fixes[0].accuracy_m == 5.0  # the default: the column was not read
    clean = read_track(_write(tmp_path, "c.csv", "timestamp,lat,lon\n0,49,8.4\n1,49.0001,8.4\n"))
    assert not any("not used" in w for w in clean.warnings)


def test_read_csv__missing_column_lists_the_accepted_names(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match="accepted names: lat: lat, latitude, lat_deg"):
        read_track(_write(tmp_path, "t.csv", "time,Breite,lon\n0,49,8\n"))


def test_check_columns__header_only(tmp_path: Path) -> None:
    from service.batch.tracks import check_columns

    p = _write(tmp_path, "t.csv", "timestamp,lat,lon,speedo\n0,49,8.4,1\n")
    assert any("'speedo'" in w for w in check_columns(p))
    with pytest.raises(TrackError, match=r"missing column\(s\) lon"):
        check_columns(_write(tmp_path, "u.csv", "timestamp,lat\n0,49\n"))
    assert check_columns(_write(tmp_path, "g.gpx", "<gpx/>")) == []


def test_read_csv__iso_times_keep_their_text(tmp_path: Path) -> None:
    rows = [
        "timestamp,lat,lon",
        "2024-05-01T12:00:00Z,49,8.4",
        "2024-05-01T12:00:00.5Z,49.0001,8.4",
    ]
    t = read_track(_write(tmp_path, "t.csv", "\n".join(rows)))
    assert [f.time_text for f in t.fixes] == ["2024-05-01T12:00:00Z", "2024-05-01T12:00:00.5Z"]
    assert t.fixes[1].t_s - t.fixes[0].t_s == pytest.approx(0.5)
    n = read_track(_write(tmp_path, "n.csv", "timestamp,lat,lon\n0,49,8.4\n1,49.0001,8.4\n"))
    assert all(f.time_text is None for f in n.fixes)


def test_check_columns__leaves_unreadable_headers_to_the_reader(tmp_path: Path) -> None:
    from service.batch.tracks import check_columns

    big = tmp_path / "big.csv"
    with open(big, "wb") as f:  # a header line longer than anything real, never read whole
        f.truncate(10 * 2**20)
    assert check_columns(big) == []
    with pytest.raises(TrackError, match="empty file"):
        check_columns(_write(tmp_path, "empty.csv", ""))
