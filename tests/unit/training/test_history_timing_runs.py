"""The history report's p99 target judged on the median of several timing runs."""

from __future__ import annotations

from typing import Any

from cdmsense.training.history_eval import DAEMON_ROW, median_run, targets_markdown


def _run(p99: float) -> dict[str, Any]:
    return {"rows": {DAEMON_ROW: {"p50_us": 20.0, "p99_us": p99}}, "load_avg_1min": 0.5}


def test_the_median_run_is_kept_with_every_runs_p99() -> None:
    chosen = median_run([_run(137.1), _run(92.1), _run(97.2), _run(111.4), _run(96.2)])
    assert chosen["rows"][DAEMON_ROW]["p99_us"] == 97.2
    assert chosen["runs"] == 5 and chosen["runs_p99_us"] == [137.1, 92.1, 97.2, 111.4, 96.2]
    # An even count takes the upper middle: a tie never rounds the verdict down.
    assert median_run([_run(90.0), _run(120.0)])["rows"][DAEMON_ROW]["p99_us"] == 120.0


def test_the_target_row_names_the_runs_range() -> None:
    timing = median_run([_run(92.1), _run(137.1), _run(97.2)])
    report = {"timing": timing, "targets": {
        "straighten_reduction": {"target": 0.25, "value": 0.03, "ci95": [-0.033, 0.094],
                                 "met": False},
        "p99_us": {"target": 100.0, "value": 97.2, "met": True}}}
    text = targets_markdown(report)
    assert "97.2 µs (load 0.5), the median of 3 runs (their p99s 92.1–137.1 µs)" in text
    assert text.rstrip().endswith("| yes |")


def _paced(history_tight: float, history_gap: float, ref_tight: float, ref_gap: float,
           ) -> dict[str, Any]:
    h, r = "history (Estimator.note_seq + predict)", "numpy reference: three 128x128 " \
        "matmuls, no ONNX"
    rows = {f"{h}, back to back": {"p50_us": 20.0, "p99_us": history_tight},
            f"{h}, 50 ms apart": {"p50_us": 300.0, "p99_us": history_gap},
            f"{r}, back to back": {"p50_us": 8.0, "p99_us": ref_tight},
            f"{r}, 50 ms apart": {"p50_us": 90.0, "p99_us": ref_gap}}
    return {"rows": rows, "gap_ms": 50.0, "load_avg_1min": 0.3, "calls": 200}


def test_the_paced_row_judges_the_daemons_pace_beside_the_reference() -> None:
    report = {"timing": median_run([_run(80.0)]), "targets": {
        "straighten_reduction": {"target": 0.25, "value": 0.03, "ci95": [-0.033, 0.094],
                                 "met": False},
        "p99_us": {"target": 100.0, "value": 80.0, "met": True}},
        "timing_paced": _paced(80.0, 640.0, 10.0, 150.0)}
    last = targets_markdown(report).splitlines()[-1]
    assert "one call 50 ms apart" in last and "640.0 µs (load 0.3), 8× its p99" in last
    assert "15× slower" in last and last.endswith("| **no**, on this VM |")
    report["timing_paced"] = _paced(40.0, 90.0, 10.0, 150.0)
    assert targets_markdown(report).endswith("| yes |")
    # A report without the paced timing keeps its two rows.
    del report["timing_paced"]
    assert len(targets_markdown(report).splitlines()) == 4
