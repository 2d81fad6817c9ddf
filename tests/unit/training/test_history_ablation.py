"""The history input ablation: the subsets' columns, the TCN and stateless arms on fewer
inputs, the seed-averaged summary, and the report's tables (training/history_ablation.py)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM
from cdmsense.training.dataset import Trial
from cdmsense.training.history_ablation import (
    COLUMNS,
    SUBSETS,
    columns,
    main,
    markdown,
    summarise,
    targets_markdown,
)
from cdmsense.training.history_tcn import WINDOW, windows


def _trial(section: int = 2, rows: int = 12, name: str = "t") -> Trial:
    x = np.arange(rows * 4, dtype=np.float64).reshape(rows, 4) + 1000.0 * np.arange(4)
    half = rows // 2
    return Trial(name=name, source=f"{name}.csv", section=section, section_source="manifest",
                 inputs=x, joints_mm=np.zeros((rows, 5, 2)),
                 index=np.arange(rows, dtype=np.int64),
                 signed_steps=np.concatenate([np.arange(half), np.arange(rows - half)[::-1]]
                                             ).astype(np.float64),
                 phase=("bend",) * half + ("straighten",) * (rows - half), pattern="paper")


def test_each_subset_keeps_its_columns_in_order() -> None:
    t = _trial(section=3)
    rl, rr, el, er = t.inputs.T
    np.testing.assert_array_equal(columns("all")(t), t.inputs)
    np.testing.assert_array_equal(columns("encoders")(t), np.stack([el, er], axis=1))
    rfs = columns("rfs")(t)
    np.testing.assert_array_equal(rfs[:, :2], np.stack([rl, rr], axis=1))
    np.testing.assert_array_equal(rfs[:, 2], DEFAULT_SECTION_DEPTHS_MM[2])  # section 3's
    np.testing.assert_array_equal(columns("rfs_no_depth")(t), np.stack([rl, rr], axis=1))
    for name in SUBSETS:
        assert columns(name)(t).shape == (t.rows, len(COLUMNS[name]))
    with pytest.raises(ValueError, match="unknown input subset"):
        columns("camera")


def test_windows_of_a_subset_keep_its_width_and_stay_causal() -> None:
    x = np.arange(30, dtype=np.float64).reshape(10, 3)
    w = windows(x, inputs=3)
    assert w.shape == (10, WINDOW, 3)
    np.testing.assert_array_equal(w[:, -1], x)
    np.testing.assert_array_equal(w[0], np.repeat(x[:1], WINDOW, axis=0))
    y = x.copy()
    y[5] += 50.0
    np.testing.assert_array_equal(windows(y, inputs=3)[:5], w[:5])


def _errors(trials: list[Trial], factor: float, seed_shift: float) -> dict[str, list[Any]]:
    """Stateless error 1 mm + shift on every row; the TCN ``factor`` times it on straightening
    rows only."""
    out: dict[str, list[Any]] = {"stateless": [], "history": []}
    for t in trials:
        base = np.full(t.rows, 1.0 + seed_shift)
        straight = np.asarray(t.phase) == "straighten"
        out["stateless"].append(base)
        out["history"].append(np.where(straight, factor * base, base))
    return out


def test_the_summary_averages_the_seeds_and_pairs_the_arms() -> None:
    trials = [_trial(section=s, name=f"t{s}{r}") for s in (1, 2) for r in range(3)]
    by_seed = {0: _errors(trials, 0.5, 0.0), 1: _errors(trials, 0.7, 1.0)}
    s = summarise(by_seed, trials)
    straight, bend = s["straighten"], s["bend"]
    # rows averaged over seeds: stateless 1.5 mm, TCN (0.5·1 + 0.7·2) / 2 = 0.95 mm
    assert straight["predictors"]["stateless"]["mean_mm"] == pytest.approx(1.5)
    assert straight["predictors"]["history"]["mean_mm"] == pytest.approx(0.95)
    assert straight["reduction_vs_stateless"]["value"] == pytest.approx(1 - 0.95 / 1.5)
    assert straight["per_seed"]["0"]["value"] == pytest.approx(0.5)
    assert straight["per_seed"]["1"]["value"] == pytest.approx(0.3)
    assert bend["reduction_vs_stateless"]["value"] == pytest.approx(0.0)
    assert s["partial"] == {"n_rows": 0, "n_trials": 0}  # no partial-cycle trial here
    assert straight["n_trials"] == 6 and straight["n_rows"] == 6 * 6


def _report(trials: list[Trial]) -> dict[str, Any]:
    by_class = summarise({0: _errors(trials, 0.5, 0.0), 1: _errors(trials, 0.9, 0.0)}, trials)
    flat = summarise({0: _errors(trials, 1.0, 0.0), 1: _errors(trials, 1.0, 0.0)}, trials)

    def subset(name: str, c: dict[str, Any]) -> dict[str, Any]:
        r = c["straighten"]["reduction_vs_stateless"]
        return {"inputs": SUBSETS[name][1], "columns": list(COLUMNS[name]), "by_class": c,
                "target": {"straighten_reduction": 0.25, "value": r["value"],
                           "ci95": r["ci95"], "met": r["value"] >= 0.25,
                           "met_by_interval": r["ci95"][0] >= 0.25}}

    return {"budget": {"training_seeds": [0, 1]},
            "subsets": {"rfs": subset("rfs", by_class), "all": subset("all", flat)}}


def test_the_tables_say_the_change_with_its_sign_and_each_seed() -> None:
    trials = [_trial(section=s, name=f"t{s}{r}") for s in (1, 2) for r in range(3)]
    report = _report(trials)
    table = markdown(report)
    rows = table.splitlines()
    assert rows[0].startswith("| inputs | rows | trials | stateless (mm) | TCN (mm) |")
    straight = next(r for r in rows if r.startswith("| rfs: R_L, R_R, section depth (mm) | "
                                                    "straighten"))
    # TCN 0.7 mm against 1.0 mm: 30 % lower, written negative; seeds -50 and -10
    assert "| 1.000 [1.000, 1.000] | 0.700 [0.700, 0.700] | -30.0 % [-30.0, -30.0] |" in straight
    assert straight.endswith("| -50.0 / -10.0 % |")
    assert not any("partial" in r for r in rows)  # a class without rows is left out
    targets = targets_markdown(report).splitlines()
    # every row: (6·1 + 6·0.7) / 12 = 0.85 mm against 1.0 mm
    assert targets[2] == ("| rfs: R_L, R_R, section depth (mm) | 1.000 / 1.000 | "
                          "-30.0 % [-30.0, -30.0] | -15.0 % [-15.0, -15.0] | yes |")
    assert targets[3].endswith("| +0.0 % [+0.0, +0.0] | +0.0 % [+0.0, +0.0] | **no** |")


def test_the_docs_table_is_regenerated_from_the_report_and_drift_is_caught(
        tmp_path: Path) -> None:
    import importlib.util

    root = Path(__file__).resolve().parents[3]
    spec = importlib.util.spec_from_file_location("docs_tables", root / "scripts/docs_tables.py")
    assert spec is not None and spec.loader is not None
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    trials = [_trial(section=s, name=f"t{s}{r}") for s in (1, 2) for r in range(3)]
    (tmp_path / "docs/data").mkdir(parents=True)
    (tmp_path / "docs/data/history-ablation.json").write_text(json.dumps(_report(trials)))
    doc = ("intro\n<!-- table:history-ablation-targets -->\nstale\n"
           "<!-- /table:history-ablation-targets -->\n")
    (tmp_path / "docs/training.md").write_text(doc)
    original = tables.ROOT
    try:
        tables.ROOT = tmp_path
        assert tables.run(check=True, root=tmp_path) == ["docs/training.md: table "
                                                         "history-ablation-targets"]
        tables.run(check=False, root=tmp_path)
        assert tables.run(check=True, root=tmp_path) == []
        written = (tmp_path / "docs/training.md").read_text()
        assert "| rfs: R_L, R_R, section depth (mm) | 1.000 / 1.000 |" in written
        # a figure typed over in the report's table is drift
        (tmp_path / "docs/training.md").write_text(written.replace("-30.0 %", "-31.0 %", 1))
        assert tables.run(check=True, root=tmp_path) != []
    finally:
        tables.ROOT = original


def test_the_cli_refuses_an_unknown_subset_and_a_missing_archive(tmp_path: Path,
                                                                 capsys: Any) -> None:
    missing = tmp_path / "none.zip"
    with pytest.raises(SystemExit) as e:
        main(["--train-data", str(missing), "--fresh", str(missing), "--subsets", "camera"])
    assert e.value.code == 2
    assert "unknown subset(s) camera" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--train-data", str(missing), "--fresh", str(missing)])
    assert "no such campaign archive" in capsys.readouterr().err


# --- with torch: the arms on fewer inputs ------------------------------------------------


def test_both_arms_train_and_predict_on_a_subset(small_archive: Path) -> None:
    pytest.importorskip("torch")
    from cdmsense.training.dataset import load_dataset, split_by_trial
    from cdmsense.training.history import HISTORY_CONFIG
    from cdmsense.training.history_ablation import train_pair
    from cdmsense.training.history_tcn import fit_tcn, step_module

    data = load_dataset(small_archive)
    split = split_by_trial(data.trials, 0)
    tr, va = data.subset(split.train), data.subset(split.validation)
    cfg = replace(HISTORY_CONFIG, width=16, batch_size=256)
    predictors, info = train_pair(tr, va, cfg, "rfs", epochs=1)
    t = va[0]
    for arm in ("stateless", "history"):
        out = predictors[arm](t)
        assert out.shape == (t.rows, 2) and np.isfinite(out).all()
    assert info["tcn_best_epoch"] == 1
    assert info["stateless_epochs_run"] == info["tcn_epochs_run"] == 1  # the same budget
    # the TCN is the stateless network plus its convolutions (and their 32 channels' inputs)
    assert 0 < info["stateless_parameters"] < info["tcn_parameters"]
    # the TCN's first convolution reads the subset's three columns, not four
    fitted = fit_tcn(tr, va, cfg, epochs=1, channels=4, features=columns("encoders"))
    assert fitted.module.net.convs[0].in_channels == 2
    assert fitted.module.x_mean.shape == (2,)
    # a TCN on an input subset is for the ablation, never exported for the daemon
    with pytest.raises(ValueError, match="four readings"):
        step_module(fitted)


def test_the_runner_writes_a_report_per_subset(small_archive: Path, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from cdmsense.training.history import HISTORY_CONFIG
    from cdmsense.training.history_ablation import evaluate

    out = tmp_path / "ablation.json"
    report = evaluate(small_archive, small_archive, subsets=["encoders"], seeds=[0, 1],
                      epochs=1, out=out, progress=False,
                      config=replace(HISTORY_CONFIG, width=16, batch_size=256))
    written = json.loads(out.read_text())
    assert written["subsets"].keys() == {"encoders"} == report["subsets"].keys()
    s = written["subsets"]["encoders"]
    assert s["columns"] == ["E_L", "E_R"]
    assert set(s["runs"]) == {"0", "1"}
    assert written["budget"]["epochs_each_arm"] == 1
    straight = s["by_class"]["straighten"]
    assert set(straight["per_seed"]) == {"0", "1"}
    lo, hi = straight["reduction_vs_stateless"]["ci95"]
    assert lo <= straight["reduction_vs_stateless"]["value"] <= hi
    assert "| encoders: E_L, E_R | straighten" in markdown(written)
