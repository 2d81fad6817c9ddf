"""Datasets for the calibration network: campaign archives and folders of CSVs, split by trial.

Accepted sources (:func:`load_dataset`):

* a campaign archive (``.zip`` with ``manifest.json``, ``paper/*.csv``, ``full/*.csv``), as
  ``cdmsense sim-dataset`` and ``GET /api/campaigns/{id}/archive`` write it;
* a folder holding such an archive unpacked (``manifest.json`` at its top);
* any folder of CSVs (searched recursively) or a single CSV, in the paper layout (exactly
  ``E_L,E_R,R_L,R_R,x1,y1,...,x5,y5``; extra columns are ignored) or the full layout. A lab's
  own files work as long as they carry those 14 columns.

One CSV is one trial. Each row is one sample: inputs ``(R_L, R_R, E_L, E_R)`` (ADC counts, mm)
and the five joints ``(x, y)`` in mm; rows without ground truth (empty joint cells) are skipped.

The section (1..5) a trial's sensors sat at, in this order of preference: the archive manifest;
a ``section`` column (the full layout may carry one); a ``_s<k>_`` / ``section<k>`` token in the
file name (the archive's names ``01_s1_r1_trial7.csv``); and last the insertion depth. With the
CDM straight both encoders read the depth, and bending changes them by equal and opposite
amounts (``E_L = d - 7.5·Θ``, ``E_R = d + 7.5·Θ``), so the median of ``(E_L + E_R) / 2`` over the
trial is the depth; the nearest of the section depths (DESIGN, ``section_depths_mm``) wins.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
import re
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM

FloatArray = npt.NDArray[np.float64]

INPUT_COLUMNS: tuple[str, ...] = ("R_L", "R_R", "E_L", "E_R")
JOINT_COLUMNS: tuple[str, ...] = tuple(f"{a}{k}" for k in range(1, 6) for a in "xy")
PAPER_COLUMNS: tuple[str, ...] = ("E_L", "E_R", "R_L", "R_R", *JOINT_COLUMNS)
N_JOINTS = 5
# Arc length of joints 1..5 along the CDM (mm): the middles of notches 5, 10, 15, 20, 25 of the
# 26 over 102.14 mm, where the section depths are too.
MARKER_ARCS_MM = np.asarray(DEFAULT_SECTION_DEPTHS_MM, dtype=np.float64)
# A depth further than this from every section depth is not a section.
SECTION_DEPTH_TOLERANCE_MM = 6.0

SectionSource = Literal["manifest", "column", "file name", "depth"]
Variant = Literal["paper", "fast", "full", "depth"]


class DatasetError(ValueError):
    """A file that cannot be read as training data; the message names the file (and column)."""


class NoCompleteRow(DatasetError):
    """A file none of whose rows has every column training needs (a trial without the camera
    has no joints x1..y5, say): callers tell it apart by its type, not by its message."""


@dataclass(frozen=True, slots=True)
class Trial:
    """One CSV: the rows of one trial at one section."""

    name: str  # unique key inside the dataset (the file stem)
    source: str  # the file it came from
    section: int
    section_source: SectionSource
    inputs: FloatArray  # (n, 4): R_L, R_R, E_L, E_R
    joints_mm: FloatArray  # (n, 5, 2)
    index: npt.NDArray[np.int64]  # row index in the trial (file order when not recorded)
    signed_steps: FloatArray | None = None  # +steps positive, -steps negative (full layout)
    phase: tuple[str, ...] | None = None
    skipped_rows: int = 0
    pattern: str | None = None  # the trial's tendon pattern (paper, partial, ...) when known
    # How far beyond its section's depth the sensors were placed (mm): its rows are labelled
    # by arc length (the body's point at the sensors' depth), not by the section's marker.
    arc_offset_mm: float = 0.0
    # The sensors' own depth of a trial placed off the sections (its spec's ``depth_mm``, the
    # manifest's or the full layout's ``depth_mm`` column), mm; None: at its section.
    depth_mm: float | None = None

    @property
    def rows(self) -> int:
        return len(self.inputs)

    @property
    def label_depth_mm(self) -> float:
        """The arc length the trial's one-joint labels are taken at, mm."""
        if self.depth_mm is not None:
            return self.depth_mm
        return float(MARKER_ARCS_MM[self.section - 1]) + self.arc_offset_mm

    @property
    def digest(self) -> str:
        """Content hash of the trial's numbers (the same for its paper and full CSV)."""
        h = hashlib.sha256()
        h.update(np.round(self.inputs, 6).astype(np.float64).tobytes())
        h.update(np.round(self.joints_mm, 6).astype(np.float64).tobytes())
        return h.hexdigest()[:16]


@dataclass(frozen=True, slots=True)
class Dataset:
    """Trials loaded from one place, with what identifies where they came from."""

    path: Path
    kind: Literal["archive", "folder", "file"]
    trials: tuple[Trial, ...]
    content_sha256: str  # of every CSV read, in trial order
    manifest_sha256: str | None = None
    source: str = "csv"  # "sim-dataset", "twin_data", "campaign archive" or "csv"
    manifest: dict[str, Any] | None = field(default=None, repr=False)

    def trial(self, name: str) -> Trial:
        for t in self.trials:
            if t.name == name:
                return t
        raise KeyError(f"no trial {name!r} in {self.path}")

    def subset(self, names: Sequence[str]) -> list[Trial]:
        return [self.trial(n) for n in names]

    def describe(self) -> dict[str, Any]:
        return {
            "path": str(self.path.resolve()), "kind": self.kind, "source": self.source,
            "manifest_sha256": self.manifest_sha256, "content_sha256": self.content_sha256,
            "trials": len(self.trials), "rows": sum(t.rows for t in self.trials),
            "trial_digests": {t.name: t.digest for t in self.trials},
            "twin": twin_of(self.manifest),
            **({"also": self.manifest["also"]} if self.manifest and "also" in self.manifest
               else {}),
        }


def twin_of(manifest: dict[str, Any] | None) -> dict[str, Any] | None:
    """``{"params", "units", "profile"}`` of the twin a campaign came from (None: a rig's)."""
    twin = (manifest or {}).get("twin")
    if not isinstance(twin, dict):
        return None
    if "params" in twin:
        return {"params": twin.get("params"), "units": twin.get("units"),
                "profile": twin.get("profile")}
    return {"params": twin, "units": None, "profile": None}


@dataclass(frozen=True, slots=True)
class Split:
    """Trial names of each part; never a row of one trial in two parts."""

    seed: int
    train: tuple[str, ...]
    validation: tuple[str, ...]
    test: tuple[str, ...]
    pinned_to_train: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {"by": "trial", "stratified_by": "section", "seed": self.seed,
                "train": list(self.train), "validation": list(self.validation),
                "test": list(self.test), "pinned_to_train": list(self.pinned_to_train)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Split:
        return cls(int(data["seed"]), tuple(data["train"]), tuple(data["validation"]),
                   tuple(data["test"]), tuple(data.get("pinned_to_train", ())))


# --- samples ------------------------------------------------------------------------------


def inputs_of(trials: Sequence[Trial]) -> FloatArray:
    if not trials:
        return np.zeros((0, 4))
    return np.concatenate([t.inputs for t in trials]).astype(np.float64)


def targets_of(trials: Sequence[Trial], variant: Variant) -> FloatArray:
    """Paper/fast: the body's point at the sensors' depth (the joint at each trial's section,
    or by arc length when placed off it); full: all five joints."""
    parts = []
    for t in trials:
        if variant in ("full", "depth"):
            parts.append(t.joints_mm.reshape(t.rows, 2 * N_JOINTS))
        elif t.depth_mm is not None:
            parts.append(point_at_arc(t.joints_mm, t.depth_mm))
        elif t.arc_offset_mm:
            parts.append(point_at_arc(t.joints_mm, MARKER_ARCS_MM[t.section - 1]
                                      + t.arc_offset_mm))
        else:
            parts.append(t.joints_mm[:, t.section - 1, :])
    if not parts:
        return np.zeros((0, 2 * N_JOINTS if variant in ("full", "depth") else 2))
    return np.concatenate(parts).astype(np.float64)


def depths_of(trials: Sequence[Trial]) -> FloatArray:
    """Per row, the depth each trial's sensors were placed at (mm): its own ``depth_mm``, or
    its section's depth plus its offset."""
    if not trials:
        return np.zeros(0)
    return np.concatenate([np.full(t.rows, t.label_depth_mm) for t in trials])


def point_at_arc(joints_mm: FloatArray, arc_mm: float) -> FloatArray:
    """The body's point at arc length ``arc_mm`` in every row, from the camera's joints.

    Near a joint the body is the circle through it and its neighbours (the base for joint 1,
    joints 3-4 for joint 5), followed from the joint by the arc length between them (the
    design's :data:`MARKER_ARCS_MM`): within a few mm of a marker that is what the camera knows
    of the body, to about 0.02 mm on the twin's C-shapes. At a marker's arc it is the marker.
    """
    j = np.asarray(joints_mm, dtype=np.float64).reshape(-1, N_JOINTS, 2)
    pts = np.concatenate([np.zeros((len(j), 1, 2)), j], axis=1)  # base first
    arcs = np.concatenate([[0.0], MARKER_ARCS_MM])
    k = int(np.argmin(np.abs(MARKER_ARCS_MM - arc_mm))) + 1  # index into pts
    last = k == N_JOINTS
    a, b, c = (pts[:, k - 2], pts[:, k - 1], pts[:, k]) if last else (
        pts[:, k - 1], pts[:, k], pts[:, k + 1])
    ab, bc, ac = b - a, c - b, c - a
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    kappa = 2.0 * cross / np.maximum(np.linalg.norm(ab, axis=1) * np.linalg.norm(bc, axis=1)
                                     * np.linalg.norm(ac, axis=1), 1e-12)
    # The circle's heading at its middle point is the outer chord's; at its end, half the
    # turn over the arc between the outer points beyond it.
    heading = np.arctan2(ac[:, 1], ac[:, 0])
    if last:
        heading = heading + 0.5 * kappa * (arcs[k] - arcs[k - 2])
    delta = float(arc_mm) - arcs[k]
    turn = kappa * delta
    safe = np.where(np.abs(kappa) < 1e-12, 1.0, kappa)
    step = np.where(np.abs(turn) < 1e-9, delta, 2.0 * np.sin(turn / 2.0) / safe)
    direction = heading + turn / 2.0
    here = pts[:, k]
    return np.stack([here[:, 0] + step * np.cos(direction),
                     here[:, 1] + step * np.sin(direction)], axis=1)


def sections_of(trials: Sequence[Trial]) -> npt.NDArray[np.int64]:
    if not trials:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.full(t.rows, t.section, dtype=np.int64) for t in trials])


def joints_of(trials: Sequence[Trial]) -> FloatArray:
    if not trials:
        return np.zeros((0, N_JOINTS, 2))
    return np.concatenate([t.joints_mm for t in trials])


# --- splitting ----------------------------------------------------------------------------


def split_by_trial(trials: Sequence[Trial], seed: int, *, validation_fraction: float = 0.2,
                   test_fraction: float = 0.2, first_to_train: bool = True) -> Split:
    """Seeded split by trial, stratified by section.

    Per section, its trials are shuffled; with three or more, at least one goes to test and one
    to validation (round(fraction · n) otherwise); the rest train. With two, one trains and one
    tests; with one, it trains. The default campaign (3 repeats) gives 5 / 5 / 5.

    ``first_to_train``: the campaign's first trial (the first in file order) is extra training
    data, and its section's other trials are split as if it were not there (the default
    campaign: section 1 gives 2 train + 1 test, no validation trial). It is the only trial that
    starts on sensors never bent before: the RFS keeps about 0.015 rad of play once bent, so
    every later trial reads ~8 ADC counts higher when straight, and the daemon meets the virgin
    state only until the first bend. Validating on it made early stopping chase that one trial
    (the full-shape model stopped at epoch 7 of 80, 1.24 mm); training on it alone for its
    section doubled the joint-1 error of the paper model.
    """
    rng = np.random.default_rng(seed)
    pinned = trials[0].name if first_to_train and trials else None
    train: list[str] = [] if pinned is None else [pinned]
    val: list[str] = []
    test: list[str] = []
    for section in sorted({t.section for t in trials}):
        names = sorted(t.name for t in trials if t.section == section)
        order = [names[i] for i in rng.permutation(len(names))]
        if pinned in order:
            order.remove(pinned)  # extra training data: the rest split as if it were not there
        n = len(order)
        if n >= 3:
            n_test = min(max(1, round(test_fraction * n)), n - 2)
            n_val = min(max(1, round(validation_fraction * n)), n - n_test - 1)
        elif n == 2:
            n_test, n_val = 1, 0
        else:
            n_test, n_val = 0, 0
        n_test = min(n_test, len(order))
        n_val = min(n_val, len(order) - n_test)
        test += order[:n_test]
        val += order[n_test:n_test + n_val]
        train += order[n_test + n_val:]
    if not train:
        raise DatasetError("no trial left to train on")
    return Split(seed, tuple(sorted(train)), tuple(sorted(val)), tuple(sorted(test)),
                 (pinned,) if pinned else ())


# --- loading ------------------------------------------------------------------------------


def load_dataset(path: Path, *,
                 section_depths_mm: Sequence[float] = DEFAULT_SECTION_DEPTHS_MM) -> Dataset:
    """Load an archive, an unpacked archive, a folder of CSVs or one CSV."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder")
    if path.is_file() and zipfile.is_zipfile(path):
        return _load_archive(path, section_depths_mm)
    if path.is_file():
        trial = parse_trial_csv(path.read_bytes(), str(path), path.stem, None,
                                section_depths_mm)
        return Dataset(path, "file", (trial,), hashlib.sha256(path.read_bytes()).hexdigest())
    manifest_path = path / "manifest.json"
    if manifest_path.is_file():
        files = {str(p.relative_to(path)): p.read_bytes()
                 for p in sorted(path.rglob("*")) if p.is_file()}
        return _from_files(path, "folder", files, section_depths_mm)
    csvs = sorted(p for p in path.rglob("*.csv") if p.is_file())
    if not csvs:
        raise DatasetError(f"{path}: no CSV files in this folder")
    # An unpacked archive without its manifest: prefer full/ over paper/ for the same stem.
    by_stem: dict[str, Path] = {}
    for p in csvs:
        key = p.stem
        if key in by_stem and by_stem[key].parent.name == "full":
            continue
        if key in by_stem and p.parent.name != "full":
            key = str(p.relative_to(path).with_suffix(""))
        by_stem[key] = p
    trials: list[Trial] = []
    digest = hashlib.sha256()
    for key, p in sorted(by_stem.items()):
        data = p.read_bytes()
        digest.update(data)
        trials.append(parse_trial_csv(data, str(p), key.replace("/", "_"), None,
                                      section_depths_mm))
    return Dataset(path, "folder", tuple(trials), digest.hexdigest())


def _load_archive(path: Path, depths: Sequence[float]) -> Dataset:
    try:
        with zipfile.ZipFile(path) as zf:
            files = {name: zf.read(name) for name in zf.namelist() if not name.endswith("/")}
    except (zipfile.BadZipFile, OSError) as exc:
        raise DatasetError(f"{path}: not a readable zip archive ({exc})") from exc
    return _from_files(path, "archive", files, depths)


def _from_files(path: Path, kind: Literal["archive", "folder"], files: dict[str, bytes],
                depths: Sequence[float]) -> Dataset:
    raw = files.get("manifest.json")
    if raw is None:
        raise DatasetError(f"{path}: archive without manifest.json")
    try:
        manifest: dict[str, Any] = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: manifest.json is not JSON ({exc})") from exc
    entries = manifest.get("trials")
    if not isinstance(entries, list) or not entries:
        raise DatasetError(f"{path}: manifest.json lists no trials")
    trials: list[Trial] = []
    digest = hashlib.sha256()
    for entry in entries:
        paths = entry.get("files", {})
        chosen = None
        for layout in ("full", "paper"):
            info = paths.get(layout)
            if info and info.get("path") in files:
                chosen = info["path"]
                break
        if chosen is None:
            raise DatasetError(f"{path}: trial {entry.get('id')} has no CSV in the archive")
        if int(entry.get("rows", 1)) == 0:
            continue
        data = files[chosen]
        digest.update(data)
        section = entry.get("section")
        trial = parse_trial_csv(data, f"{path}!{chosen}", Path(chosen).stem,
                                int(section) if section is not None else None, depths)
        pattern = entry.get("pattern") or (entry.get("spec") or {}).get("pattern")
        if pattern:
            trial = dataclasses.replace(trial, pattern=str(pattern))
        offset = entry.get("depth_offset_mm", (entry.get("spec") or {}).get("depth_offset_mm"))
        if offset:
            trial = dataclasses.replace(trial, arc_offset_mm=float(offset))
        depth = entry.get("depth_mm", (entry.get("spec") or {}).get("depth_mm"))
        if isinstance(depth, int | float) and not isinstance(depth, bool):
            trial = dataclasses.replace(trial, depth_mm=float(depth))
        trials.append(trial)
    source = manifest.get("source") or "campaign archive"
    if source == "campaign archive" and manifest.get("twin"):
        source = "sim-dataset"
    return Dataset(path, kind, tuple(trials), digest.hexdigest(),
                   hashlib.sha256(raw).hexdigest(), str(source), manifest)


_SECTION_IN_NAME = re.compile(r"(?:^|[_\-. ])(?:s|sec|section)[_\-]?([1-5])(?=$|[_\-. ])",
                              re.IGNORECASE)


def section_from_name(stem: str) -> int | None:
    m = _SECTION_IN_NAME.search(stem)
    return int(m.group(1)) if m else None


def section_from_depth(inputs: FloatArray, depths: Sequence[float], where: str) -> int:
    """The section whose depth is nearest the median of (E_L + E_R) / 2."""
    depth = float(np.median((inputs[:, 2] + inputs[:, 3]) / 2.0))
    dist = [abs(depth - d) for d in depths]
    k = int(np.argmin(dist))
    if dist[k] > SECTION_DEPTH_TOLERANCE_MM:
        raise DatasetError(
            f"{where}: cannot tell the section: mean insertion depth {depth:.2f} mm is "
            f"{dist[k]:.1f} mm from the nearest section depth ({depths[k]:.2f} mm); name the "
            f"file with _s<k>_ or use an archive with a manifest")
    return k + 1


def parse_trial_csv(data: bytes, where: str, name: str, section: int | None,
                    depths: Sequence[float] = DEFAULT_SECTION_DEPTHS_MM) -> Trial:
    """One trial from CSV bytes; every problem names ``where`` and the column."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{where}: not UTF-8 text ({exc})") from exc
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise DatasetError(f"{where}: empty file") from None
    missing = [c for c in PAPER_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{where}: missing column(s) {', '.join(missing)} (the paper layout "
                           f"is {','.join(PAPER_COLUMNS)})")
    col = {c: header.index(c) for c in header}
    need = [*INPUT_COLUMNS, *JOINT_COLUMNS]
    inputs: list[list[float]] = []
    joints: list[list[float]] = []
    index: list[int] = []
    steps: list[float] = []
    phases: list[str] = []
    has_steps = "commanded_steps" in col and "direction" in col
    has_phase = "phase" in col
    skipped = 0
    section_cells: list[str] = []
    depth_cells: set[str] = set()
    for line_no, cells in enumerate(reader, start=2):
        if not cells or all(not c.strip() for c in cells):
            continue
        if len(cells) < len(header):
            raise DatasetError(f"{where}: line {line_no} has {len(cells)} cells, the header "
                               f"{len(header)}")
        values: dict[str, float] = {}
        for c in need:
            cell = cells[col[c]].strip()
            if cell == "" and c in JOINT_COLUMNS:
                values[c] = math.nan
                continue
            try:
                v = float(cell)
            except ValueError:
                raise DatasetError(f"{where}: line {line_no}, column {c}: {cell!r} is not a "
                                   f"number") from None
            if not math.isfinite(v) and c in INPUT_COLUMNS:
                raise DatasetError(f"{where}: line {line_no}, column {c}: {cell!r} is not "
                                   f"finite")
            values[c] = v
        js = [values[c] for c in JOINT_COLUMNS]
        if any(math.isnan(v) for v in js):
            skipped += 1
            continue
        inputs.append([values[c] for c in INPUT_COLUMNS])
        joints.append(js)
        if "index" in col:
            try:
                index.append(int(cells[col["index"]]))
            except ValueError:
                raise DatasetError(f"{where}: line {line_no}, column index: "
                                   f"{cells[col['index']]!r} is not an integer") from None
        else:
            index.append(line_no - 2)
        if has_steps:
            sign = -1.0 if cells[col["direction"]].strip() == "negative" else 1.0
            try:
                steps.append(sign * float(cells[col["commanded_steps"]]))
            except ValueError:
                raise DatasetError(f"{where}: line {line_no}, column commanded_steps: "
                                   f"{cells[col['commanded_steps']]!r} is not a number") from None
        if has_phase:
            phases.append(cells[col["phase"]].strip())
        if "section" in col:
            section_cells.append(cells[col["section"]].strip())
        if "depth_mm" in col and (cell := cells[col["depth_mm"]].strip()):
            depth_cells.add(cell)
    if not inputs:
        raise NoCompleteRow(f"{where}: no row with all of {', '.join(need)} filled in")
    x = np.asarray(inputs, dtype=np.float64)
    own_depth = _trial_depth(depth_cells, where)
    source: SectionSource
    if section is not None:
        source = "manifest"
    elif section_cells and len(set(section_cells)) == 1:
        try:
            section = int(float(section_cells[0]))
        except ValueError:
            raise DatasetError(f"{where}: column section: {section_cells[0]!r} is not 1..5") \
                from None
        source = "column"
    elif (named := section_from_name(name)) is not None:
        section, source = named, "file name"
    elif own_depth is not None:  # placed off the sections: the nearest names it
        section = int(np.argmin([abs(own_depth - d) for d in depths])) + 1
        source = "depth"
    else:
        section, source = section_from_depth(x, depths, where), "depth"
    if not 1 <= section <= N_JOINTS:
        raise DatasetError(f"{where}: section {section} outside 1..5")
    depth_mm = own_depth
    return Trial(
        name=name, source=where, section=section, section_source=source, inputs=x,
        joints_mm=np.asarray(joints, dtype=np.float64).reshape(-1, N_JOINTS, 2),
        index=np.asarray(index, dtype=np.int64),
        signed_steps=np.asarray(steps, dtype=np.float64) if has_steps else None,
        phase=tuple(phases) if has_phase else None, skipped_rows=skipped, depth_mm=depth_mm,
    )


def _trial_depth(cells: set[str], where: str) -> float | None:
    """The trial's own depth from its ``depth_mm`` column (one value for the whole trial)."""
    if not cells:
        return None
    if len(cells) > 1:
        raise DatasetError(f"{where}: column depth_mm holds {len(cells)} different depths; a "
                           "trial has one")
    cell = next(iter(cells))
    try:
        depth = float(cell)
    except ValueError:
        raise DatasetError(f"{where}: column depth_mm: {cell!r} is not a number") from None
    if not math.isfinite(depth):
        raise DatasetError(f"{where}: column depth_mm: {cell!r} is not finite")
    return depth
