"""The shipped scan intervals (issue 15): the reading model's calibration parses into the radius
the daemon streams, and both committed coverage reports (the fresh pair and its replicate,
``bash scripts/evaluate_scan_fusion.sh``) are of this reading model and meet the target."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from cdmsense.shape.fusion import ReadingModel

ROOT = Path(__file__).resolve().parents[3]
MODEL = ROOT / "models" / "scan-fusion.json"
REPORTS = ("docs/data/scan-intervals.json", "docs/data/scan-intervals-replicate.json")


def test_the_shipped_calibration_is_the_one_the_daemon_reads() -> None:
    model = ReadingModel.load(MODEL)
    intervals = model.scan_intervals()
    assert intervals is not None
    block = json.loads(MODEL.read_text())["intervals"]
    rule = block["radius"]
    assert list(intervals.scale) == rule["scale"]
    assert intervals.uneven_scale_rad == rule.get("uneven_scale_rad")
    assert (intervals.scale_whole_body is None) == (rule.get("scale_whole_body") is None)
    # The block's own scale is the covariance alone, the first candidate it tried (what a
    # reader from before the radius key streams, and the report's "before").
    alone = [c for c in block["candidates"]
             if c["uneven_scale_rad"] is None and "scale_whole_body" not in c]
    assert [c["scale"] for c in alone] == [block["scale"]]


@pytest.mark.parametrize("report", REPORTS)
def test_the_committed_reports_are_of_the_shipped_model(report: str) -> None:
    data = json.loads((ROOT / report).read_text())
    assert data["model_sha256"] == hashlib.sha256(MODEL.read_bytes()).hexdigest(), (
        f"{report} is stale: run bash scripts/evaluate_scan_fusion.sh")
    lo, hi = data["target"]
    for name, entry in data["sets"].items():
        for part in ("every_shown_row", "after_a_sweep"):
            total = entry[part]["total"]
            assert total["n_trials"] >= 5
            assert lo <= total["coverage"] <= hi, (report, name, part, total["coverage"])
