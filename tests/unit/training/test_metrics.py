"""Table I, R² and the numpy baselines."""

from __future__ import annotations

import numpy as np

from cdmsense.training.baselines import fit_baseline
from cdmsense.training.metrics import PAPER_TABLE_I, markdown_table, r2_score, table_i


def test_table_i_per_section_for_the_paper_model() -> None:
    truth = np.zeros((10, 2))
    pred = np.zeros((10, 2))
    pred[:, 0] = np.arange(10) % 5 + 1.0  # error = section number
    sections = np.arange(10) % 5 + 1
    t = table_i(truth, pred, sections, full=False)
    assert t["mean_mm"] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert t["total_mean_mm"] == 3.0 and t["n"] == 10
    assert t["se_mm"][0] == 0.0
    assert np.isclose(t["total_se_mm"], np.std(pred[:, 0], ddof=1) / np.sqrt(10))


def test_table_i_per_joint_for_the_full_model() -> None:
    truth = np.zeros((4, 10))
    pred = np.zeros((4, 10))
    pred[:, 9] = 3.0  # y5 off by 3
    t = table_i(truth, pred, np.ones(4, dtype=np.int64), full=True)
    assert t["mean_mm"] == [0.0, 0.0, 0.0, 0.0, 3.0]
    assert np.isclose(t["total_mean_mm"], 0.6)


def test_markdown_table_has_the_paper_row_format() -> None:
    md = markdown_table([{"name": "m", "mean_mm": [0.1] * 5, "se_mm": [0.01] * 5,
                          "sd_mm": [0.2] * 5, "total_mean_mm": 0.1, "total_se_mm": 0.01,
                          "total_sd_mm": 0.2, "r2": 0.99991}, PAPER_TABLE_I])
    lines = md.splitlines()
    assert lines[0].startswith("| model | | joint 1 | joint 2 | joint 3 | joint 4 | joint 5 |")
    assert "| paper (Table I) | mean (mm) | 0.238 | 1.070 | 1.260 | 1.250 | 1.430 | 0.968 |" in md
    assert "| | SE (mm) | 0.0688 | 0.4140 | 0.7350 | 0.9390 | 0.7930 | 0.2750 | |" in md
    assert "0.99991" in md


def test_r2_and_baselines() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 4))
    y = np.stack([x[:, 0] ** 2 + x[:, 1], x[:, 2] * x[:, 3]], axis=1)
    lin = fit_baseline(x, y, 1)
    poly = fit_baseline(x, y, 2, ridge=1e-6)
    assert r2_score(y, poly.predict(x)) > 0.999 > r2_score(y, lin.predict(x))
    assert np.isclose(r2_score(y, y), 1.0)
