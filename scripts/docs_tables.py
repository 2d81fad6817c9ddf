"""Write every table of figures in the docs from the report JSON files, or check that they match.

A table in ``docs/*.md`` or ``README.md`` lives between two markers::

    <!-- table:NAME -->
    ...generated, never typed...
    <!-- /table:NAME -->

``NAME`` picks the renderer below and the JSON it reads (``models/*.report.json``,
``models/tradeoff.json``, ``docs/data/*.json``). ``python scripts/docs_tables.py`` rewrites the
tables; ``--check`` changes nothing and exits 1 naming every table that differs from its JSON
(``tests/unit/test_docs_tables.py`` runs it).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "daemon"))

from cdmsense.training import new_unit_md  # noqa: E402
from cdmsense.training.report_md import (  # noqa: E402
    ablation_markdown,
    fmt,
    fmt_ci,
    per_trial_markdown,
    phases_markdown,
    table_i_markdown,
)

DOCS = ("README.md", "docs/training.md", "docs/simulator.md")
BLOCK = re.compile(r"(<!-- table:(?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- /table:(?P=name) -->)",
                   re.DOTALL)
MODELS = ("paper", "fast", "full")


def _load(rel: str) -> Any:
    return json.loads((ROOT / rel).read_text())


def _set(report: dict[str, Any], name: str | None = None) -> dict[str, Any]:
    sets = report["sets"]
    if name is None:
        return sets[0]
    return next(s for s in sets if s["name"] == name)


def _fresh(model: str) -> dict[str, Any]:
    return _load(f"docs/data/evaluation/{model}/report.json")


def _model_row(report: dict[str, Any], s: dict[str, Any]) -> dict[str, Any]:
    row = dict(s["table_i"][0])
    row["name"] = f"{report['model']} (w{report['architecture']['width']})"
    return row


def table_fresh() -> str:
    """Table I on the fresh campaign: every shipped model, then the baselines (fitted on the
    fast model's training trials), then the paper."""
    rows = []
    for m in MODELS:
        report = _fresh(m)
        rows.append(_model_row(report, _set(report, "fresh")))
    base = _set(_fresh("fast"), "fresh")["table_i"][1:]
    return table_i_markdown(rows + base, bold_first=False)


def table_fresh_paper_way() -> str:
    """The paper's network trained the paper's way (15 trials), on the same fresh campaign."""
    report = _load("docs/data/evaluation/paper/report.json")
    s = _set(report, "fresh")
    rows = [_model_row(report, s), *s["table_i"][1:]]
    return table_i_markdown(rows, bold_first=True)


def table_ablation(model: str) -> Callable[[], str]:
    def render() -> str:
        path = ("docs/data/evaluation/paper/report.json" if model == "paper-way"
                else f"docs/data/evaluation/{model}/report.json")
        s = _set(_load(path), "fresh")
        geometric = next((r for r in s["table_i"] if r["name"].startswith("geometric")), None)
        return ablation_markdown(s["ablation"], geometric, s["table_i"][0])
    return render


def table_phases(model: str) -> Callable[[], str]:
    def render() -> str:
        return phases_markdown(_set(_fresh(model), "fresh")["phases"])
    return render


def table_per_trial(model: str) -> Callable[[], str]:
    def render() -> str:
        return per_trial_markdown(_set(_fresh(model), "fresh")["per_trial"])
    return render


def table_out_of_family() -> str:
    lines = ["| set | family | model | joint 1 | joint 2 | joint 3 | joint 4 | joint 5 | "
             "total [95 % CI] |", "|---|---|---|---|---|---|---|---|---|"]
    for m in ("paper", "fast"):
        report = _fresh(m)
        for s in report["sets"]:
            if s["name"] == "fresh":
                continue
            r = s["table_i"][0]
            note = (s.get("family") or {}).get("note", "")
            lines.append(f"| {s['name']} | {note} | {report['model']} | "
                         + " | ".join(fmt(v) for v in r["mean_mm"]) + " | "
                         + fmt_ci(r["total"]["mean_mm"], r["total"]["ci95_mm"]) + " |")
    return "\n".join(lines)


def table_scan_fusion() -> str:
    """Scan fusion against the single-reading full-shape network (docs/data/scan-fusion.json),
    with the network's own figure on the paper-loop campaign of the same family beside it."""
    data = _load("docs/data/scan-fusion.json")
    full = _fresh("full")
    lines = ["| set | predictor | rows scored | joint 1 | joint 2 | joint 3 | joint 4 | joint 5 "
             "| total [95 % CI] | trials |", "|---|---|---|---|---|---|---|---|---|---|"]
    rows = (("scan_fusion", "scan fusion", "after the level's sweep reached 86 mm"),
            ("scan_fusion_every_row", "scan fusion", "every bent row (causal)"),
            ("full", "full (single reading)", "after the level's sweep reached 86 mm"),
            ("scan_fusion_at_sections", "scan fusion", "swept, racks within 3 mm of a section"),
            ("full_at_sections", "full (single reading)",
             "swept, racks within 3 mm of a section"))
    for name, entry in data["sets"].items():
        for key, who, scored in rows:
            if key not in entry:
                continue
            t = entry[key]
            lines.append(f"| {name} | {who} | {scored} ({t['n_rows']}) | "
                         + " | ".join(fmt(v) for v in t["mean_mm"]) + " | "
                         + fmt_ci(t["total_mean_mm"], t["total_ci95_mm"])
                         + f" | {t['n_trials']} |")
        ref = next((x for x in full["sets"] if x["name"] == name), None)
        if ref is not None:
            r = ref["table_i"][0]
            lines.append(f"| {name} | full (single reading), reference | its own paper-loop "
                         f"campaign of this family, sensors at the sections ({r['n_rows']}) | "
                         + " | ".join(fmt(v) for v in r["mean_mm"]) + " | "
                         + fmt_ci(r["total"]["mean_mm"], r["total"]["ci95_mm"])
                         + f" | {r['n_trials']} |")
    return "\n".join(lines)


def table_own_test() -> str:
    rows = []
    for m in MODELS:
        report = _load(f"models/{m}.report.json")
        s = _set(report)
        rows.append(_model_row(report, s))
    return table_i_markdown(rows, bold_first=False)


def table_tradeoff() -> str:
    data = _load("models/tradeoff.json")
    lines = ["| model | outputs | width | precision | ONNX (MB) | total mean error (mm) | "
             "joint 5 (mm) | p50 (µs) | p99 (µs) | p50 speed-up |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    base = next(r for r in data["rows"] if r["name"] == "paper")
    for r in data["rows"]:
        outs = "5 joints" if r["variant"] == "full" else "1 joint"
        lines.append(f"| {r['name']} | {outs} | {r['width']} | {r['precision']} | "
                     f"{r['onnx_mb']:.2f} | {fmt(r['total_mean_mm'])} | {fmt(r['mean_mm'][4])} | "
                     f"{r['p50_us']:.1f} | {r['p99_us']:.1f} | "
                     f"{base['p50_us'] / r['p50_us']:.1f}× |")
    return "\n".join(lines)


def table_calibration() -> str:
    data = _load("docs/data/calibration.json")
    lines = ["| model, training data | runs | joint 1 | joint 2 | joint 3 | joint 4 | joint 5 | "
             "total (spread over runs) |", "|---|---|---|---|---|---|---|---|"]
    for row in data["rows"]:
        lo, hi = row["total_range_mm"]
        lines.append(f"| {row['name']} | {row['runs']} | "
                     + " | ".join(fmt(v) for v in row["mean_mm"])
                     + f" | {fmt(row['total_mean_mm'])} ({fmt(lo)}..{fmt(hi)}) |")
    target = data["target"]
    lines.append("| target: the paper ± 50 % per joint, total 0.63..1.30 | | "
                 + " | ".join(f"{fmt(0.5 * v)}..{fmt(1.5 * v)}" for v in target["mean_mm"])
                 + " | 0.630..1.300 |")
    return "\n".join(lines)


def table_arc_window() -> str:
    data = _load("docs/data/arc-window.json")
    offsets = data["offsets_mm"]
    lines = ["| labels the model was trained on | " + " | ".join(f"{d:+.1f} mm" for d in offsets)
             + " |", "|---|" + "---|" * len(offsets)]
    for name, errs in data["mean_error_mm"].items():
        lines.append(f"| {name} | " + " | ".join(fmt(v) for v in errs) + " |")
    return "\n".join(lines)


def table_rfs_response() -> str:
    data = _load("docs/data/rfs-response.json")
    lines = ["| bend | source | source's R/R_flat | twin's units (R/R_flat) |",
             "|---|---|---|---|"]
    for row in data["checks"]:
        lo, hi = row["twin_range"]
        lines.append(f"| {row['bend']} | {row['source']} | {row['source_value']} | "
                     f"{lo:.2f} .. {hi:.2f} |")
    return "\n".join(lines)


def _verdict(ok: bool) -> str:
    return "**met**" if ok else "**not met**"


def table_targets() -> str:
    """Issue 13's targets against the fresh campaign's reports."""
    paper_report = _load("docs/data/evaluation/paper/report.json")
    fast_report = _fresh("fast")
    paper = _set(paper_report, "fresh")
    fast = _set(fast_report, "fresh")
    p = paper["table_i"][0]
    paper_joints = [0.238, 1.07, 1.26, 1.25, 1.43]
    lines = ["| target | wanted | got [95 % CI over trials] | |", "|---|---|---|---|"]
    total = p["total"]
    lines.append(f"| paper's network, the paper's way: total | 0.63 .. 1.30 mm | "
                 f"{fmt_ci(total['mean_mm'], total['ci95_mm'])} | "
                 f"{_verdict(0.63 <= total['mean_mm'] <= 1.30)} |")
    for k, (got, ref) in enumerate(zip(p["joints"], paper_joints, strict=True), start=1):
        lines.append(f"| ... joint {k} | {fmt(0.5 * ref)} .. {fmt(1.5 * ref)} mm | "
                     f"{fmt_ci(got['mean_mm'], got['ci95_mm'])} | "
                     f"{_verdict(0.5 * ref <= got['mean_mm'] <= 1.5 * ref)} |")
    means = p["mean_mm"]
    growing = all(a < b for a, b in itertools.pairwise(means))
    shown = (" < " if growing else ", ").join(fmt(v) for v in means)
    lines.append(f"| ... errors growing from base to tip | joint 1 < ... < joint 5 | {shown} | "
                 f"{_verdict(growing)} |")
    for label, s in (("fast recipe, 45 trials", fast), ("the paper's 15 trials", paper)):
        rows = {(r["subset"], r["kind"].split(" ")[0]): r for r in s["ablation"]}
        for kind in ("network", "polynomial"):
            both = rows.get(("all", kind)) or (s["table_i"][0] if kind == "network" else None)
            enc = rows.get(("encoders", kind))
            if both is None or enc is None:
                continue
            b, e = both["total"], enc["total"]
            ratio = e["mean_mm"] / b["mean_mm"]
            apart = (b["ci95_mm"] is not None and e["ci95_mm"] is not None
                     and b["ci95_mm"][1] < e["ci95_mm"][0])
            lines.append(f"| four inputs against the encoders alone ({kind}, {label}) | ≥ 1.5× "
                         f"better, intervals apart | {fmt_ci(b['mean_mm'], b['ci95_mm'])} vs "
                         f"{fmt_ci(e['mean_mm'], e['ci95_mm'])}: {ratio:.2f}× | "
                         f"{_verdict(ratio >= 1.5 and apart)} |")
    f = fast["table_i"][0]
    poly = next(r for r in fast["table_i"] if r["name"].startswith("polynomial"))
    lines.append(f"| best shipped model (fast): total | ≤ 0.5 mm | "
                 f"{fmt_ci(f['total']['mean_mm'], f['total']['ci95_mm'])} | "
                 f"{_verdict(f['total']['mean_mm'] <= 0.5)} |")
    lines.append(f"| ... better than the polynomial baseline | below "
                 f"{fmt_ci(poly['total']['mean_mm'], poly['total']['ci95_mm'])} | "
                 f"{fmt(f['total']['mean_mm'])} | "
                 f"{_verdict(f['total']['mean_mm'] < poly['total']['mean_mm'])} |")
    return "\n".join(lines)


# make model's own check (15 fresh trials), and the same models on 30 fresh trials (the command
# is in docs/training.md): the second has the narrower interval.
INTERVAL_CHECKS = (("models/intervals.json", "make model's check"),
                   ("docs/data/intervals-fresh30.json", "30-trial check"),
                   ("docs/data/intervals-depth.json", "uniform depths, single samples"),
                   ("docs/data/intervals-depth-blind.json", "uniform depths, blind seed 77"),
                   ("docs/data/intervals-history.json", "mixed patterns, row by row"),
                   ("docs/data/intervals-history-single.json", "mixed patterns, single samples"))


def table_intervals(rel: str) -> Callable[[], str]:
    """Issue 15: coverage of the shipped models' 90 % intervals on a fresh campaign."""
    def render() -> str:
        from cdmsense.training.intervals import coverage_markdown

        return coverage_markdown(_load(rel))

    return render


def _coverage_target_row(model: str, label: str, lo: float, hi: float,
                         t: dict[str, Any]) -> str:
    """One row of the coverage target's table from a report's pooled coverage ``t``."""
    ci = t["ci95"]
    got = f"{100 * t['coverage']:.1f} %" + (
        f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else "")
    return (f"| 90 % intervals cover held-out joints | {model} | {t['n_trials']} ({label}) | "
            f"{100 * lo:.0f} … {100 * hi:.0f} % | {got} | "
            f"{_verdict(lo <= t['coverage'] <= hi)} |")


def table_intervals_target() -> str:
    """Issue 15's target "90 % intervals cover 85–95 % of held-out joints", per model."""
    lines = ["| target | model | fresh trials | wanted | got [95 % CI over trials] | |",
             "|---|---|---|---|---|---|"]
    for rel, label in INTERVAL_CHECKS:
        report = _load(rel)
        lo, hi = report["target"]
        for row in report["models"]:
            t = (row["coverage"] or {}).get("total")
            if t:
                lines.append(_coverage_target_row(row["model"], label, lo, hi, t))
    # The partner intervals' blind campaigns (scripts/partner_intervals.sh), with the radii
    # the daemon streams for the full and depth models.
    report = _load(PARTNER_INTERVALS)
    lo, hi = report["target"]
    for row in report["models"]:
        for s in row["sets"]:
            if s["set"].startswith("blind"):
                label = f"{s['set'].split(' (')[0]}, uniform depths"
                lines.append(_coverage_target_row(row["model"], label, lo, hi,
                                                  s["partner"]["total"]))
    return "\n".join(lines)


PARTNER_INTERVALS = "docs/data/intervals-partner.json"


def table_intervals_partner(kind: str) -> Callable[[], str]:
    """Issue 15: the full and depth models' partner intervals on every fresh campaign
    (``kind`` "coverage"), and the floor/quantile alternatives ("floors")."""
    def render() -> str:
        from cdmsense.training import partner_intervals

        report = _load(PARTNER_INTERVALS)
        return (partner_intervals.markdown(report) if kind == "coverage"
                else partner_intervals.floors_markdown(report))

    return render


def table_history_intervals_classes() -> str:
    """Issue 15: the history model's coverage per row class (docs/data/intervals-history.json,
    scripts/history_intervals.sh)."""
    from cdmsense.training.history_intervals import classes_markdown

    return classes_markdown(_load("docs/data/intervals-history.json"))


SCAN_INTERVALS = "docs/data/scan-intervals.json"


def table_scan_intervals() -> str:
    """Issue 15: the scan joints' 90 % intervals on fresh scan campaigns."""
    from cdmsense.training.scan_intervals import markdown

    return markdown(_load(SCAN_INTERVALS))


def table_scan_intervals_target() -> str:
    """The scan joints' rows of the intervals target (every row a scan shows, and the rows
    after a level's sweep)."""
    report = _load(SCAN_INTERVALS)
    lo, hi = report["target"]
    lines = ["| target | scan set | fresh trials | wanted | got [95 % CI over trials] | |",
             "|---|---|---|---|---|---|"]
    for part, label in (("every_shown_row", "every row a scan shows"),
                        ("after_a_sweep", "rows after a level's sweep")):
        for name, entry in report["sets"].items():
            t = entry[part]["total"]
            ci = t["ci95"]
            got = f"{100 * t['coverage']:.1f} %" + (
                f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci else "")
            lines.append(f"| 90 % intervals cover held-out scan joints | {name} | "
                         f"{t['n_trials']} ({label}) | {100 * lo:.0f} … {100 * hi:.0f} % | "
                         f"{got} | {_verdict(lo <= t['coverage'] <= hi)} |")
    return "\n".join(lines)


def table_scan_intervals_replicate() -> str:
    """The scan joints' intervals on the replicate pair of fresh scan campaigns."""
    from cdmsense.training.scan_intervals import markdown

    return markdown(_load("docs/data/scan-intervals-replicate.json"))


def table_scan_intervals_alternatives() -> str:
    """The scan joints' intervals: the alternatives tried, on the same rows."""
    from cdmsense.training.scan_intervals_alternatives import markdown

    return markdown(_load("docs/data/scan-intervals-alternatives.json"))


def table_scan_intervals_before_after() -> str:
    """The scan joints' intervals: the covariance alone against the shipped radii."""
    from cdmsense.training.scan_intervals import markdown_before_after

    return markdown_before_after(_load(SCAN_INTERVALS))


def table_twin_vs_paper() -> str:
    d = _load("docs/data/simulator.json")
    h = d["hysteresis_deg"]
    r = d["rl_adc"]
    de = d["delta_e_at_full_mm"]
    rows = [
        ("RFS noise, one sample (std)", f"{d['adc_noise_lsb']:.2f} LSB",
         "not quantified; the paper averages during a settling period"),
        ("hysteresis (largest bend–straighten gap, same steps)",
         f"joint 1: {h['joint 1']:.2f}°, joint 5: {h['joint 5']:.2f}°, tip: {h['tip']:.2f}°",
         "\"reduced significantly by pretension, notably more pronounced at the tip\""),
        ("E_L, E_R at +1440 steps, sensors at joint 5 (zeroed straight)",
         f"{de['L']:+.2f} mm, {de['R']:+.2f} mm", "measured, not given as numbers"),
        ("E_R − E_L, bending against straightening (largest gap)",
         f"{d['delta_e_hysteresis_mm']:.2f} mm", "–"),
        ("R_L at 0 / +90° / −90° (tip section)",
         f"{r['flat']:.0f} / {r['plus_90']:.0f} / {r['minus_90']:.0f} ADC",
         "\"asymmetry of the RFS when bending in opposing directions\""),
        ("R_L, bending against straightening (largest gap)",
         f"{d['rl_hysteresis_adc']:.1f} ADC", "–"),
    ]
    lines = [f"| quantity | twin ({d['profile']}, seed {d['seed']}) | paper |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines)


def table_history(kind: str) -> Callable[[], str]:
    """Issue 15 item 2: the history model against the stateless one (docs/data/history.json)."""

    def render() -> str:
        from cdmsense.training.history_eval import (
            markdown,
            reductions_markdown,
            targets_markdown,
            timing_markdown,
        )
        from cdmsense.training.history_residuals import bins_markdown
        from cdmsense.training.history_residuals import markdown as residuals_markdown

        report = _load("docs/data/history.json")
        if kind in ("residuals", "residual-bins"):  # where the stateless error is
            render = residuals_markdown if kind == "residuals" else bins_markdown
            return render(report["residuals"])
        return {"accuracy": markdown, "timing": timing_markdown, "targets": targets_markdown,
                "reductions": reductions_markdown}[kind](report)

    return render


def table_history_ablation(kind: str, rel: str = "docs/data/history-ablation.json"
                           ) -> Callable[[], str]:
    """Issue 15 item 2: where history helps, the TCN against the stateless network per input
    subset (``rel``: one budget's report; scripts/evaluate_history_ablation.sh writes them)."""

    def render() -> str:
        from cdmsense.training.history_ablation import markdown, targets_markdown

        report = _load(rel)
        return {"accuracy": markdown, "targets": targets_markdown}[kind](report)

    return render


def table_new_unit(render: Callable[[dict[str, Any]], str]) -> Callable[[], str]:
    """Issue 15's new sensor unit (``scripts/new_unit.py`` writes the report)."""
    return lambda: render(_load("docs/data/new_unit/report.json"))


def table_any_depth() -> str:
    """Issue 15: the depth model at any depth, beside the baseline, its ablation and the full
    model at the sections (docs/data/any-depth.json, scripts/any_depth.sh)."""
    report = _load("docs/data/any-depth.json")
    rows = [{**r, "name": f"{r['name']}: {r['where']}"} for r in report["rows"]]
    return table_i_markdown(rows)


def table_any_depth_bins() -> str:
    """The depth model's any-depth error by where the sensors sat, and the target's verdict."""
    report = _load("docs/data/any-depth.json")
    lines = ["| sensors | trials | total mean error (mm) [95 % CI over trials] |",
             "|---|---|---|"]
    for b in report["depth_bins"]:
        lines.append(f"| {b['where']} | {b['trials']} | "
                     f"{fmt_ci(b['total']['mean_mm'], b['total']['ci95_mm'])} |")
    t = report["target"]
    total = report["rows"][0]["total"]
    lines.append(f"| **all (target ≤ {t['total_mean_mm_at_most']:g} mm)** | "
                 f"{report['rows'][0]['n_trials']} | "
                 f"**{fmt_ci(total['mean_mm'], total['ci95_mm'])}**: "
                 f"{_verdict(t['met_by_mean'])} by the mean, "
                 f"{_verdict(t['met_by_ci_upper'])} by the interval's upper end |")
    return "\n".join(lines)


RENDERERS: dict[str, Callable[[], str]] = {
    "new-unit": table_new_unit(new_unit_md.before_after_table),
    "new-unit-spaces": table_new_unit(new_unit_md.spaces_table),
    "new-unit-sections": table_new_unit(new_unit_md.sections_table),
    "any-depth": table_any_depth,
    "any-depth-bins": table_any_depth_bins,
    "twin-vs-paper": table_twin_vs_paper,
    "targets": table_targets,
    "table-i-fresh": table_fresh,
    "table-i-paper-way": table_fresh_paper_way,
    "ablation-fast": table_ablation("fast"),
    "ablation-paper-way": table_ablation("paper-way"),
    "phases-fast": table_phases("fast"),
    "per-trial-fast": table_per_trial("fast"),
    "out-of-family": table_out_of_family,
    "table-i-own-test": table_own_test,
    "tradeoff": table_tradeoff,
    "calibration": table_calibration,
    "arc-window": table_arc_window,
    "rfs-response": table_rfs_response,
    "history-accuracy": table_history("accuracy"),
    "history-timing": table_history("timing"),
    "history-targets": table_history("targets"),
    "history-reductions": table_history("reductions"),
    "history-residuals": table_history("residuals"),
    "history-residual-bins": table_history("residual-bins"),
    "history-ablation": table_history_ablation("accuracy"),
    "history-ablation-targets": table_history_ablation("targets"),
    "history-ablation-e60-targets": table_history_ablation(
        "targets", "docs/data/history-ablation-e60.json"),
    "intervals": table_intervals("models/intervals.json"),
    "intervals-fresh30": table_intervals("docs/data/intervals-fresh30.json"),
    "intervals-depth": table_intervals("docs/data/intervals-depth.json"),
    "intervals-depth-blind": table_intervals("docs/data/intervals-depth-blind.json"),
    "intervals-history": table_intervals("docs/data/intervals-history.json"),
    "intervals-history-classes": table_history_intervals_classes,
    "intervals-history-single": table_intervals("docs/data/intervals-history-single.json"),
    "intervals-target": table_intervals_target,
    "intervals-partner": table_intervals_partner("coverage"),
    "intervals-partner-floors": table_intervals_partner("floors"),
    "scan-fusion": table_scan_fusion,
    "scan-intervals": table_scan_intervals,
    "scan-intervals-target": table_scan_intervals_target,
    "scan-intervals-before-after": table_scan_intervals_before_after,
    "scan-intervals-replicate": table_scan_intervals_replicate,
    "scan-intervals-alternatives": table_scan_intervals_alternatives,
}


def render(text: str, where: str) -> tuple[str, list[str]]:
    """``text`` with every table block regenerated, and the names of those that changed."""
    changed: list[str] = []

    def replace(m: re.Match[str]) -> str:
        name = m.group("name")
        if name not in RENDERERS:
            raise SystemExit(f"{where}: unknown table {name!r} (known: {', '.join(RENDERERS)})")
        body = RENDERERS[name]().rstrip("\n") + "\n"
        if body != m.group("body"):
            changed.append(name)
        return m.group(1) + body + m.group(4)

    return BLOCK.sub(replace, text), changed


def run(check: bool, root: Path = ROOT) -> list[str]:
    """Regenerate (or, with ``check``, only compare) every doc's tables; returns the diffs."""
    diffs = []
    for rel in DOCS:
        path = root / rel
        if not path.is_file():
            continue
        text = path.read_text()
        new, changed = render(text, rel)
        diffs += [f"{rel}: table {name}" for name in changed]
        if changed and not check:
            # Atomically: the evaluations regenerate the tables from parallel jobs
            # (scripts/regenerate_reports.sh), and a reader must never see half a doc.
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            tmp.write_text(new)
            os.replace(tmp, path)
    return diffs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="change nothing; exit 1 if a table differs from its JSON")
    args = parser.parse_args(argv)
    diffs = run(args.check)
    for d in diffs:
        print(("differs: " if args.check else "rewrote: ") + d)
    return 1 if args.check and diffs else 0


if __name__ == "__main__":
    raise SystemExit(main())
