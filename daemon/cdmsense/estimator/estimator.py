"""The daemon's estimator: a model registry over folders, one active ONNX session, latency.

``Estimator(model_dirs, active=None, threads=1, budget_us=1000)`` scans the folders for
``*.onnx`` files with sidecars, activates ``active`` (a name or a path) or else the first usable
of ``preferred`` (``PREFERRED``; the daemon without a camera passes
``PREFERRED_WITHOUT_CAMERA``: the depth model, then the full-shape model). The first folder
is the user's (the data directory's ``models/``): a model there is used over one of the same
name in a later folder (the shipped ``models/``), which it *shadows* (listed with the entry,
logged at WARNING once per scan that changes), and uploads (:mod:`cdmsense.estimator.install`)
go there.
:meth:`Estimator.predict` runs one sample through the active session and returns the joint at
the sensor's section (all five with a full-shape model); every call's latency goes into the
active model's histogram, and a warning is logged once when the recent p99 leaves the budget
(and a line when it is back). :meth:`Estimator.activate` builds and checks the new session first
and only then swaps the one reference ``predict`` reads, so a running stream never sees a half-
loaded model.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric

from cdmsense.estimator.intervals import JointRadii, PartnerRadii, partner_of, radii_of
from cdmsense.estimator.latency import LatencyHistogram
from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.sidecar import ModelError, load_sidecar
from cdmsense.estimator.state import HistoryOnnxModel, HistoryResets, load_model

log = logging.getLogger(__name__)

DEFAULT_BUDGET_US = 1000.0
FIGURES: tuple[str, ...] = ("fig6", "fig7", "fig8")  # training curves, scans, shapes (paper)
PREFERRED: tuple[str, ...] = ("fast", "paper", "full", "depth")
# Without a camera the sensors are the only source of the whole shape: a model of all five
# joints first, the one that answers at every depth before the one that answers at sections.
PREFERRED_WITHOUT_CAMERA: tuple[str, ...] = ("depth", "full", "fast", "paper")
BUDGET_CHECK_EVERY = 256
_NO_RADII: JointRadii = (None,) * 5


class UnknownModel(KeyError):
    """No model of that name in the registry."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown model"


class NoActiveModel(RuntimeError):
    """predict() without an active model."""


@dataclass(frozen=True, slots=True)
class JointEstimate:
    n: int  # joint 1 (proximal) .. 5 (distal)
    x_mm: float
    y_mm: float
    # Radius (mm) of the circle around (x, y) that holds the true joint 90 % of the time on
    # held-out trials (the model's calibration, cdmsense.estimator.intervals); None without one.
    r90_mm: float | None = None


@dataclass(frozen=True, slots=True)
class Estimate:
    model: str
    joints: tuple[JointEstimate, ...]  # the section's joint, or all five (full-shape model)
    latency_us: float  # the ONNX Runtime call

    @property
    def joints_mm(self) -> dict[int, tuple[float, float]]:
        """``{joint: (x, y)}`` — the form the shape stream reads."""
        return {j.n: (j.x_mm, j.y_mm) for j in self.joints}

    @property
    def r90_mm(self) -> dict[int, float]:
        """``{joint: radius}`` of the joints that carry a calibrated 90 % interval (mm)."""
        return {j.n: j.r90_mm for j in self.joints if j.r90_mm is not None}


@dataclass(frozen=True, slots=True)
class ModelEntry:
    """One registry row: a usable model's summary, or a broken one's error."""

    name: str
    path: Path
    ok: bool
    error: str | None = None
    sidecar: dict[str, Any] = field(default_factory=dict, repr=False)
    shadows: tuple[Path, ...] = ()  # the same name in later folders, not used

    def figure_paths(self) -> dict[str, Path]:
        """The model's figures beside it (``<name>.fig6.png`` .. ``fig8``), those that exist."""
        found = {}
        for fig in FIGURES:
            path = self.path.with_name(f"{self.name}.{fig}.png")
            if path.is_file():
                found[fig] = path
        return found

    def summary(self) -> dict[str, Any]:
        sc = self.sidecar
        arch = sc.get("architecture", {})
        test = sc.get("metrics", {}).get("test", {})
        ds = sc.get("dataset", {})
        return {
            "name": self.name, "path": str(self.path), "ok": self.ok, "error": self.error,
            "variant": sc.get("variant"), "outputs": sc.get("output_joints"),
            "width": arch.get("width"), "precision": arch.get("precision"),
            "parameters": arch.get("parameters"), "onnx_bytes": sc.get("onnx_bytes"),
            "metrics": {"mean_mm": test.get("mean_mm"), "se_mm": test.get("se_mm"),
                        "ci95_mm": test.get("ci95_mm"),
                        "total_mean_mm": test.get("total_mean_mm"),
                        "total_se_mm": test.get("total_se_mm"),
                        "total_ci95_mm": test.get("total_ci95_mm"), "r2": test.get("r2"),
                        "n_trials": test.get("n_trials"), "n_rows": test.get("n_rows"),
                        "ci_method": (test.get("total") or {}).get("ci_method")}
            if test else None,
            "dataset": {"source": ds.get("source"), "path": ds.get("path"),
                        "kind": ds.get("kind"), "trials": ds.get("trials"),
                        "rows": ds.get("rows"), "manifest_sha256": ds.get("manifest_sha256"),
                        "split": _split_summary(sc.get("split"))} if ds else None,
            "software": sc.get("software", {}).get("cdmsense"),
            "created_at": sc.get("created_at"),
            "figures": sorted(self.figure_paths()),
            "shadows": [str(p) for p in self.shadows],
        }


def _split_summary(split: Any) -> dict[str, Any] | None:
    """How the dataset's trials were split (by trial, never by row): counts per part."""
    if not isinstance(split, dict):
        return None
    out: dict[str, Any] = {"by": split.get("by"), "stratified_by": split.get("stratified_by")}
    for part in ("train", "validation", "test"):
        trials = split.get(part)
        out[part] = len(trials) if isinstance(trials, list) else None
    return out


def _intervals_kind(active: _Active | None) -> str | None:
    """What the active model's ``r90_mm`` are: per reading (with its partner), fixed, none."""
    if active is None:
        return None
    if active.partner is not None and active.partner_radii is not None:
        return f"per reading: scaled by the distance to {active.partner.name}'s estimate"
    return None if active.radii is None else "fixed per joint"


def scan_models(dirs: Sequence[Path]) -> dict[str, ModelEntry]:
    """Every ``*.onnx`` under ``dirs`` (not recursive), sidecar-checked; first folder wins,
    and its entry lists the files of the same name it shadows."""
    found: dict[str, ModelEntry] = {}
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            continue
        for path in sorted(d.glob("*.onnx")):
            first = found.get(path.stem)
            if first is not None:
                found[path.stem] = replace(first, shadows=(*first.shadows, path))
                continue
            try:
                sc = load_sidecar(path)
            except ModelError as exc:
                found[path.stem] = ModelEntry(path.stem, path, False, str(exc))
                continue
            found[path.stem] = ModelEntry(path.stem, path, True, None, sc.raw)
    return found


@dataclass(slots=True)
class _Active:
    model: OnnxModel | HistoryOnnxModel
    latency: LatencyHistogram
    all_joints: bool
    history: HistoryResets | None = None  # a stateful model's reset rules (estimator.state)
    radii: JointRadii | None = None
    # Radii that follow the reading (estimator.intervals.PartnerRadii) and the model they ask.
    partner_radii: PartnerRadii | None = None
    partner: OnnxModel | None = None
    # The partner's calls, this activation's alone: a model without a partner shows none.
    partner_latency: LatencyHistogram | None = None
    # The calling thread's CPU time per estimate (``cpu_clock``): this activation's alone.
    cpu: LatencyHistogram | None = None


class Estimator:
    """Registry, active session, per-call latency histogram and budget watch."""

    def __init__(self, model_dirs: Sequence[Path], *, active: str | Path | None = None,
                 threads: int = 1, budget_us: float = DEFAULT_BUDGET_US,
                 window: int = 4096, preferred: Sequence[str] = PREFERRED,
                 cpu_clock: bool = False) -> None:
        self.model_dirs = [Path(d) for d in model_dirs]
        # Also read the thread's CPU clock around each estimate: when the wall-clock p99 leaves
        # the budget, it tells a slow model from a call that waited for a core. The reads
        # (~1 µs each here, a system call) sit outside the timed window, so the latency
        # figures do not include them; the daemon turns it on.
        self.cpu_clock = cpu_clock
        self.threads = threads
        self.budget_us = budget_us
        self._window = window
        self._lock = threading.Lock()
        self._entries: dict[str, ModelEntry] = {}
        self._shadowed: dict[str, tuple[Path, ...]] = {}
        self._histograms: dict[str, LatencyHistogram] = {}
        self._active: _Active | None = None
        self._over_budget = False
        self.budget_warnings = 0
        self.calls = 0
        self.rescan()
        if active is not None:
            self.activate(active)
        else:
            for name in (*preferred, *sorted(self._entries)):
                entry = self._entries.get(name)
                if entry is None or not entry.ok:
                    continue
                try:
                    self.activate(name)
                    break
                except ModelError as exc:
                    log.warning("model %s not usable: %s", name, exc)

    # --- registry -----------------------------------------------------------------------------

    def origin(self, path: Path) -> str:
        """``user`` (the first folder), ``shipped`` (a later one) or ``file`` (elsewhere)."""
        if path.parent == self.model_dirs[0]:
            return "user"
        return "shipped" if path.parent in self.model_dirs[1:] else "file"

    @property
    def user_dir(self) -> Path:
        """The folder whose models win over the others' and where uploads go."""
        return self.model_dirs[0]

    def rescan(self) -> dict[str, ModelEntry]:
        entries = scan_models(self.model_dirs)
        shadowed = {name: e.shadows for name, e in entries.items() if e.shadows}
        with self._lock:
            self._entries = entries
            changed = shadowed != self._shadowed
            self._shadowed = shadowed
        if changed:
            for name, hidden in sorted(shadowed.items()):
                log.warning("model %s: using %s over %s (a model in an earlier folder wins)",
                            name, entries[name].path, ", ".join(str(p) for p in hidden))
        return entries

    def models(self) -> list[dict[str, Any]]:
        """The registry, each with ``active`` and its latency so far (None if never used)."""
        active = self.active_name
        out = []
        for name, entry in sorted(self.rescan().items()):
            row = entry.summary()
            row["active"] = name == active
            row["origin"] = self.origin(entry.path)
            hist = self._histograms.get(name)
            row["latency_us"] = None if hist is None or hist.count == 0 else {
                "calls": hist.count, "p50": hist.recent_quantile_us(0.5),
                "p99": hist.recent_quantile_us(0.99), "max": hist.max_us}
            out.append(row)
        return out

    @property
    def active_name(self) -> str | None:
        a = self._active
        return None if a is None else a.model.name

    @property
    def active_model(self) -> OnnxModel | HistoryOnnxModel | None:
        a = self._active
        return None if a is None else a.model

    def activate(self, name: str | Path) -> ModelEntry:
        """Load, check and switch to a model; raises UnknownModel or ModelError, keeping the old.

        ``name`` is a registry name (``str``) or a model file (``Path``).

        Blocking (reads the file and builds a session: ~0.1 s for the paper's 16.8 MB); call it
        from a thread in async code.
        """
        path: Path | None = None
        key = str(name)
        if isinstance(name, Path):  # a file, e.g. --model; a str is only ever a registry name
            path = name
            key = path.stem
        else:
            entry = self._entries.get(key) or self.rescan().get(key)
            if entry is None:
                raise UnknownModel(f"no model named {key!r} in "
                                   f"{', '.join(str(d) for d in self.model_dirs)}")
            if not entry.ok:
                raise ModelError(entry.error or f"model {key} is not usable")
            path = entry.path
        # May raise: the old one stays active. A history model starts without history.
        model = load_model(path, threads=self.threads)
        history = None
        if isinstance(model, HistoryOnnxModel):
            history = HistoryResets(model.reset)
            history.by_reason["activate"] = 1
        rule, partner = self._partner_for(model)
        with self._lock:
            hist = self._histograms.setdefault(model.name, LatencyHistogram(self._window))
            previous = self.active_name
            self._active = _Active(model, hist, model.sidecar.all_joints, history,
                                   radii_of(model.sidecar.raw, model.name), rule, partner,
                                   None if partner is None else LatencyHistogram(self._window),
                                   LatencyHistogram(self._window) if self.cpu_clock else None)
            self._over_budget = False
            if model.name not in self._entries:
                self._entries[model.name] = ModelEntry(model.name, path, True, None,
                                                       model.sidecar.raw)
        log.info("estimator: model %s active (was %s), %s, %d thread(s)", model.name, previous,
                 path, self.threads)
        return self._entries[model.name]

    def _partner_for(self, model: OnnxModel | HistoryOnnxModel
                     ) -> tuple[PartnerRadii | None, OnnxModel | None]:
        """The model's partner rule and the partner's session, when its sidecar has one and the
        registry holds that very file (by sha256) as a full-shape model; else (None, None):
        its fixed radii are used, and the reason is logged."""
        rule = partner_of(model.sidecar.raw, model.name)
        if rule is None or not isinstance(model, OnnxModel) or not model.sidecar.all_joints:
            return None, None
        entry = self._entries.get(rule.model)
        why = None
        if entry is None or not entry.ok:
            why = "is not in the registry"
        elif (entry.sidecar or {}).get("onnx_sha256") != rule.onnx_sha256:
            why = "is not the file its intervals were calibrated against (sha256)"
        if why is None and entry is not None:
            try:
                partner = load_model(entry.path, threads=self.threads)
            except ModelError as exc:
                why = f"does not load ({exc})"
            else:
                if isinstance(partner, OnnxModel) and partner.sidecar.all_joints:
                    return rule, partner
                why = "is not a full-shape model"
        log.warning("model %s: its interval partner %s %s; its fixed radii are used",
                    model.name, rule.model, why)
        return None, None

    # --- inference ----------------------------------------------------------------------------

    @property
    def any_depth(self) -> bool:
        """The active model takes the sensors' depth as an input: it answers at every depth,
        not only at a section (the shape stream then asks it on every sample)."""
        a = self._active
        return a is not None and a.model.takes_depth

    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float,
                section: int, depth_mm: float | None = None) -> Estimate:
        """The joint at ``section`` (1..5) — or all five with a full-shape model — in mm.

        ``depth_mm`` reaches a depth model only (None: the encoders' mean)."""
        active = self._active  # one read: a concurrent activate() cannot tear this call
        if active is None:
            raise NoActiveModel("no model is active (none found in "
                                f"{', '.join(str(d) for d in self.model_dirs)})")
        if not 1 <= section <= 5:
            raise ValueError(f"section {section} outside 1..5")
        cpu = active.cpu
        c0 = time.thread_time_ns() if cpu is not None else 0
        t0 = time.perf_counter_ns()
        model = active.model
        # A history model has no depth input (estimator.state): it gets the four readings.
        out = (model.predict_one(rl, rr, el_mm, er_mm, depth_mm)
               if depth_mm is not None and isinstance(model, OnnxModel)
               else model.predict_one(rl, rr, el_mm, er_mm))
        latency_us = (time.perf_counter_ns() - t0) / 1000.0
        if cpu is not None:
            cpu.record((time.thread_time_ns() - c0) / 1000.0)
        active.latency.record(latency_us)
        self.calls += 1
        if self.calls % BUDGET_CHECK_EVERY == 0:
            self._check_budget(active)
        radii = active.radii or _NO_RADII
        if (active.partner is not None and active.partner_radii is not None
                and active.partner_latency is not None):
            # Radii that follow the reading. The estimate is complete without them, so the
            # partner's call is timed on its own (status: intervals_p50_us, intervals_p99_us),
            # not against the estimate's budget; the stream's frame latency includes both.
            t1 = time.perf_counter_ns()
            other = active.partner.predict_one(rl, rr, el_mm, er_mm, depth_mm)
            radii = active.partner_radii.radii(out, other)
            active.partner_latency.record((time.perf_counter_ns() - t1) / 1000.0)
        if active.all_joints:
            joints = tuple(JointEstimate(k + 1, float(out[2 * k]), float(out[2 * k + 1]),
                                         radii[k]) for k in range(5))
        else:
            joints = (JointEstimate(section, float(out[0]), float(out[1]),
                                    radii[section - 1]),)
        return Estimate(active.model.name, joints, latency_us)

    def note_seq(self, seq: int) -> None:
        """The seq of the sample the next :meth:`predict` gets: a history model's history is
        reset when it does not follow the last one (``estimator.state``); else nothing."""
        active = self._active
        if active is not None and active.history is not None:
            active.history.note_seq(seq)

    def on_link_event(self, kind: str) -> None:
        """A rig link event (``connected``, ``lost``, ...): resets a history model's state."""
        active = self._active
        if active is not None and active.history is not None:
            active.history.on_link_event(kind)

    def _check_budget(self, active: _Active) -> None:
        p99 = active.latency.recent_quantile_us(0.99)
        if p99 is None:
            return
        if p99 > self.budget_us and not self._over_budget:
            self._over_budget = True
            self.budget_warnings += 1
            log.warning("estimator: model %s p99 latency %.0f µs is over the %.0f µs budget "
                        "(last %d calls)", active.model.name, p99, self.budget_us,
                        active.latency.recent_count)
        elif p99 <= self.budget_us and self._over_budget:
            self._over_budget = False
            log.info("estimator: model %s p99 latency %.0f µs back within the budget",
                     active.model.name, p99)

    # --- status and metrics -------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        active = self._active
        hist = None if active is None else active.latency
        partner_latency = None if active is None else active.partner_latency
        cpu = None if active is None else active.cpu
        sc = {} if active is None else active.model.sidecar.raw
        return {
            "active": None if active is None else active.model.name,
            "variant": sc.get("variant"),
            "outputs": sc.get("output_joints"),
            "p50_us": None if hist is None else hist.recent_quantile_us(0.5),
            "p99_us": None if hist is None else hist.recent_quantile_us(0.99),
            # The same calls' CPU time on their thread (null unless cpu_clock): far below
            # p99_us, the rest of p99_us was the call waiting for a core, not the model.
            "cpu_p50_us": None if cpu is None else cpu.recent_quantile_us(0.5),
            "cpu_p99_us": None if cpu is None else cpu.recent_quantile_us(0.99),
            "calls": 0 if hist is None else hist.count,
            "budget_us": self.budget_us,
            "over_budget": self._over_budget,
            "warnings": self.budget_warnings,
            "threads": self.threads,
            "models": len(self._entries),
            "history_resets": None if active is None or active.history is None
            else dict(active.history.by_reason),
            "intervals": _intervals_kind(active),
            "intervals_p50_us": None if partner_latency is None
            else partner_latency.recent_quantile_us(0.5),
            "intervals_p99_us": None if partner_latency is None
            else partner_latency.recent_quantile_us(0.99),
        }

    def collect_metrics(self) -> Iterator[Metric]:
        for name, hist in sorted(self._histograms.items()):
            yield from hist.prometheus("cdmsense_estimator_latency_seconds",
                                       "ONNX Runtime time per estimate", {"model": name})
        budget = GaugeMetricFamily("cdmsense_estimator_budget_seconds",
                                   "latency budget per estimate")
        budget.add_metric([], self.budget_us / 1e6)
        yield budget
        warnings = CounterMetricFamily("cdmsense_estimator_budget_warnings",
                                       "times the recent p99 left the latency budget")
        warnings.add_metric([], float(self.budget_warnings))
        yield warnings
        p99 = GaugeMetricFamily("cdmsense_estimator_p99_seconds",
                                "recent p99 latency of the active model", labels=["model"])
        active = self._active
        if active is not None:
            value = active.latency.recent_quantile_us(0.99)
            p99.add_metric([active.model.name], 0.0 if value is None else value / 1e6)
        yield p99
        info = GaugeMetricFamily("cdmsense_estimator_active_model",
                                 "1 for the active model", labels=["model"])
        if active is not None:
            info.add_metric([active.model.name], 1.0)
        yield info
