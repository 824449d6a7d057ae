"""docs/SERVICE.md lists every setting of ``service.settings.Settings``, and no other."""

from __future__ import annotations

import re
from pathlib import Path

from service.settings import Settings

DOC = Path(__file__).resolve().parents[2] / "docs" / "SERVICE.md"


def _rows() -> dict[str, str]:
    rows = {}
    for line in DOC.read_text(encoding="utf-8").splitlines():
        m = re.match(r"\| `LANENAV_([A-Z0-9_]+)` \|(.*)", line)
        if m:
            rows[m.group(1).lower()] = m.group(2)
    return rows


def test_service_doc__one_row_per_setting():
    rows = _rows()
    assert sorted(rows) == sorted(Settings.model_fields)


def test_service_doc__numeric_defaults_match_the_settings():
    rows = _rows()
    wrong = []
    for name, field in Settings.model_fields.items():
        default = field.default
        if isinstance(default, bool) or not isinstance(default, int | float):
            continue
        cells = [c.strip().strip("`") for c in rows[name].split("|")]
        shown = [c.split()[0].strip("`") for c in cells if c and c[0].isdigit()]
        if not any(float(s) == default or abs(float(s) - default) < 1e-4 for s in shown):
            wrong.append(f"{name}: settings {default}, doc {rows[name]}")
    assert not wrong, "\n".join(wrong)
