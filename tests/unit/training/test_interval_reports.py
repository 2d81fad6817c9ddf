"""The README's promise on the intervals, against the committed reports: every coverage check
the docs list (scripts/docs_tables.py's INTERVAL_CHECKS and the partner intervals' campaigns,
with the radii the daemon streams) holds 85–95 % of the held-out joints, pooled."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]


def test_every_listed_interval_check_holds_85_to_95_percent() -> None:
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        from docs_tables import INTERVAL_CHECKS, PARTNER_INTERVALS
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    seen = 0
    for rel, label in INTERVAL_CHECKS:
        report = json.loads((ROOT / rel).read_text())
        lo, hi = report["target"]
        for row in report["models"]:
            total = (row["coverage"] or {}).get("total")
            assert total, (rel, row["model"])
            assert lo <= total["coverage"] <= hi, (label, row["model"], total["coverage"])
            seen += 1
    partner = json.loads((ROOT / PARTNER_INTERVALS).read_text())
    for row in partner["models"]:
        for s in row["sets"]:
            got = s["partner"]["total"]["coverage"]
            assert 0.85 <= got <= 0.95, (row["model"], s["set"], got)
            seen += 1
    assert seen >= 25
