"""Radii that follow the reading: a full-shape model's 90 % radius scaled by how far a partner
model's estimate is (estimator.intervals.PartnerRadii), in the estimator, and its fallbacks."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdmsense.estimator import Estimator
from cdmsense.estimator.intervals import INTERVALS_FORMAT, PARTNER_KIND, PartnerRadii, partner_of
from support.onnx_models import ModelFactory

FIXED = [0.2, 0.4, 0.8, 1.6, 3.2]
FLOOR = [0.01, 0.02, 0.03, 0.04, 0.05]
Q = [2.5, 2.4, 2.3, 2.2, 2.1]  # per joint


def rule(partner: str = "b", sha: str = "x", **over: Any) -> dict[str, Any]:
    return {"kind": PARTNER_KIND, "model": partner, "onnx_sha256": sha, "quantile": Q,
            "floor_mm": FLOOR, **over}


def with_partner(path: Path, block: dict[str, Any] | None) -> None:
    sidecar = path.with_suffix(".json")
    raw = json.loads(sidecar.read_text())
    raw["intervals"] = {"format": INTERVALS_FORMAT, "level": 0.9, "radius_mm": FIXED,
                        **({} if block is None else {"partner": block})}
    sidecar.write_text(json.dumps(raw))


def sha_of(path: Path) -> str:
    return str(json.loads(path.with_suffix(".json").read_text())["onnx_sha256"])


def test_the_radius_is_the_quantile_times_floor_plus_the_partners_distance() -> None:
    r = PartnerRadii("b", "x", tuple(Q), tuple(FLOOR))
    est = np.arange(10, dtype=np.float64)
    other = est.copy()
    other[0] += 3.0
    other[1] += 4.0  # joint 1: 5 mm apart
    other[9] -= 1.0  # joint 5: 1 mm apart
    got = r.radii(est, other)
    assert got == pytest.approx([2.5 * (0.01 + 5.0), 2.4 * 0.02, 2.3 * 0.03, 2.2 * 0.04,
                                 2.1 * (0.05 + 1.0)])


@pytest.mark.parametrize("bad", [
    rule(kind="other"), rule(floor_mm=[0.1] * 4), rule(floor_mm=[0.1, 0.1, 0.1, 0.1, -1]),
    rule(quantile=[2.0] * 4), rule(quantile=[2.0, 2.0, 2.0, 2.0, 0.0]), rule(quantile=2.0),
    rule(quantile="xxxxx"), rule(floor_mm=[0.1, 0.1, 0.1, 0.1, math.inf]),
    {"kind": PARTNER_KIND}, "not a block",
])
def test_a_broken_rule_is_logged_and_ignored(bad: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert partner_of({"intervals": {"partner": bad}}, "m") is None
    assert "partner intervals are not usable" in caplog.text
    assert partner_of({"intervals": {}}) is None and partner_of({}) is None


def test_the_estimator_asks_the_partner_and_streams_radii_that_follow_the_reading(
        make_model: ModelFactory, tmp_path: Path) -> None:
    b = make_model("b", "full", scale=2.0)  # the partner: twice this model's answer
    a = make_model("a", "full")
    with_partner(a, rule("b", sha_of(b)))
    est = Estimator([tmp_path], active="a")
    for reading in ((500.0, 510.0, 50.0, 50.0), (520.0, 505.0, 40.0, 61.0)):
        got = est.predict(*reading, section=3)
        mine = [(j.x_mm, j.y_mm) for j in got.joints]
        # the linear test model: the partner's estimate is 2x, so the distance is |estimate|
        want = [q * (f + math.hypot(x, y)) for q, f, (x, y) in zip(Q, FLOOR, mine, strict=True)]
        assert [j.r90_mm for j in got.joints] == pytest.approx(want, rel=1e-5)
    assert got.r90_mm != dict(enumerate(FIXED, start=1))
    status = est.status()
    assert status["intervals"] == "per reading: scaled by the distance to b's estimate"
    # the partner's calls are timed on their own, not in the estimate's latency
    assert status["intervals_p50_us"] is not None and status["intervals_p50_us"] > 0


@pytest.mark.parametrize("case", ["missing", "other file", "one joint"])
def test_without_its_very_partner_the_model_keeps_its_fixed_radii(
        make_model: ModelFactory, tmp_path: Path, case: str,
        caplog: pytest.LogCaptureFixture) -> None:
    a = make_model("a", "full")
    sha = "0" * 64
    if case == "other file":
        make_model("b", "full", scale=2.0)  # a "b" that is not the calibrated one
    elif case == "one joint":
        sha = sha_of(make_model("b", "paper"))
    with_partner(a, rule("b", sha))
    with caplog.at_level(logging.WARNING):
        est = Estimator([tmp_path], active="a")
    got = est.predict(500.0, 510.0, 50.0, 50.0, section=3)
    assert [j.r90_mm for j in got.joints] == FIXED
    assert est.status()["intervals"] == "fixed per joint"
    assert est.status()["intervals_p50_us"] is None
    assert "its interval partner b" in caplog.text and "fixed radii are used" in caplog.text
