"""docs/cli.md's table of estimates.csv says what estimator/rows.py writes."""

from __future__ import annotations

import re

from helpers import REPO

from estimator.rows import COLUMNS, TEXT_COLUMNS


def test_the_estimates_table_lists_every_column_in_order_with_its_unit():
    text = (REPO / "docs" / "cli.md").read_text(encoding="utf-8")
    section = text[text.index("### estimates.csv") :]
    rows = re.findall(r"^\| `(\w+)` \| ([^|]+) \|", section, flags=re.M)
    expected = [(c.name, c.unit or "—") for c in COLUMNS] + [(c.name, "text") for c in TEXT_COLUMNS]
    assert [(name, unit.strip()) for name, unit in rows[: len(expected)]] == expected
