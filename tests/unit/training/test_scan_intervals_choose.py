"""The scan intervals' calibration across shape families (issue 15): two synthetic families
whose errors the filter's SD gets wrong differently, one by how uneven the fused profile is,
and by phase. The covariance alone (one scale per joint, the old calibration) covers one
family too much and the other too little; the chosen candidate covers each near 90 %."""

from __future__ import annotations

import numpy as np
import pytest

from cdmsense.shape.fusion_intervals import candidate_radii
from cdmsense.training.scan_intervals import WHOLE_BODY_DEPTH_MM, ScoredRows, choose
from cdmsense.training.stats import error_table


def family(rng: np.random.Generator, n: int, *, uneven_hi: float, gain: float) -> ScoredRows:
    """Rows with the filter's SD, an uneven bend in [0, uneven_hi), half of them read; the
    error is Rayleigh around SD × (1 + uneven / 0.05) × gain, halved once read."""
    sd = rng.uniform(0.2, 2.0, (n, 5))
    uneven = rng.uniform(0.0, uneven_hi, n)
    deepest = np.where(rng.random(n) < 0.5, 86.0, 40.0)
    spread = sd * ((1 + uneven / 0.05) * gain * np.where(deepest >= WHOLE_BODY_DEPTH_MM, 0.5,
                                                         1.0))[:, None]
    err = np.linalg.norm(rng.normal(size=(n, 5, 2)), axis=2) * spread / np.sqrt(2)
    table = error_table(["t"], [1], [n], ["bend"] * n, np.zeros((n, 10)), np.zeros((n, 10)), True)
    table.errors[:] = err
    return ScoredRows(table, sd, uneven, deepest, None, np.zeros(n), np.ones(n))


def coverage(candidate: dict[str, object], rows: ScoredRows, read_only: bool = False) -> float:
    r = candidate_radii(candidate["scale"], candidate.get("scale_whole_body"),  # type: ignore[arg-type]
                        candidate.get("uneven_scale_rad"),  # type: ignore[arg-type]
                        candidate.get("whole_body_depth_mm"),  # type: ignore[arg-type]
                        rows.sd_mm, rows.uneven_rad, rows.deepest_mm)
    inside = rows.errors.errors <= r
    return float(inside[rows.whole_body_read].mean() if read_only else inside.mean())


@pytest.mark.parametrize("seed", [0, 1])
def test_the_chosen_radius_covers_each_family_and_the_covariance_alone_does_not(
        seed: int) -> None:
    rng = np.random.default_rng(seed)
    even = {"uneven_hi": 0.01, "gain": 1.0}  # C-shapes: nearly even, the SD about right
    s_like = {"uneven_hi": 0.15, "gain": 1.0}  # S-shapes: uneven, off by more than the SD
    chosen = choose([family(rng, 3000, **even), family(rng, 3000, **s_like)])
    assert chosen["uneven_scale_rad"] is not None and "scale_whole_body" in chosen
    alone = next(c for c in chosen["candidates"]
                 if c["uneven_scale_rad"] is None and "scale_whole_body" not in c)
    fresh = [family(rng, 6000, **even), family(rng, 6000, **s_like)]
    for rows in fresh:
        assert coverage(chosen, rows) == pytest.approx(0.9, abs=0.025)
        assert coverage(chosen, rows, read_only=True) == pytest.approx(0.9, abs=0.025)
    # The old calibration: one scale per joint over both families together.
    old = [coverage(alone, rows) for rows in fresh]
    assert old[0] > 0.95 and old[1] < 0.86


def test_a_family_the_sd_gets_right_keeps_the_covariance_alone() -> None:
    rng = np.random.default_rng(5)
    # The uneven bend carries no information: no inflation is needed, none is chosen
    # (the first candidate within the tie gap is the one with the least machinery).
    rows = []
    for _ in range(2):
        r = family(rng, 4000, uneven_hi=0.1, gain=1.0)
        r.errors.errors[:] = (np.linalg.norm(rng.normal(size=(4000, 5, 2)), axis=2)
                              * r.sd_mm / np.sqrt(2))
        rows.append(r)
    chosen = choose(rows)
    assert chosen["uneven_scale_rad"] is None and "scale_whole_body" not in chosen
