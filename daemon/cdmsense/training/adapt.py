"""``cdmsense adapt``: a trained model on a replaced flex-sensor unit, from one calibration trial.

Flex sensors are cheap and get replaced; two units of the same part differ by up to ±30 % in
flat resistance and bend response, enough to put a model trained on the old unit several mm
off. Instead of a new campaign, one short trial with the camera (its joints are the ground
truth) fits an affine map of the two RFS inputs (:mod:`cdmsense.training.input_map`, four
numbers) in front of the frozen network, and the map goes into the ONNX graph
(:mod:`cdmsense.training.adapted_onnx`). Why this and not a refit of the normalisation or the
last layer: four parameters are well determined by one trial's few hundred rows; the network's
knowledge of the geometry (encoders to shape) stays untouched; and the fit needs only ONNX
Runtime and SciPy. ``docs/training.md`` ("A new sensor unit") has the measured comparison of
the map's spaces.

The adapted model is written into the data directory's ``models/`` (never over a shipped
model), checked exactly as the daemon loads it, with a sidecar that records the source model
(name, ONNX digest), the calibration trial (file, name, digest, rows) and the fitted map.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cdmsense.estimator.install import Upload, check_name, install_model
from cdmsense.estimator.model import OnnxModel
from cdmsense.estimator.sidecar import ModelError
from cdmsense.training.dataset import (
    Dataset,
    DatasetError,
    NoCompleteRow,
    Trial,
    Variant,
    inputs_of,
    load_dataset,
    targets_of,
)
from cdmsense.training.input_map import MAP_SPACES, MapFit, MapSpace, fit_input_map

ADAPTED_SUFFIX = "-adapted"
MAX_EXPORT_DIFF_MM = 1e-3  # the graph's answer against the numpy map's, as train's export
MIN_CALIBRATION_ROWS = 20
# A sensor whose reading moves less than this over the trial was not bent: its scale would be
# fitted to noise (a full loop at section 5 moves each sensor by a few hundred counts).
MIN_RFS_SPAN_ADC = 15.0


class AdaptError(ValueError):
    """An adaptation that cannot be done as asked (the message says why and what to do)."""


@dataclass(frozen=True, slots=True)
class AdaptResult:
    onnx_path: Path
    fit: MapFit
    trial: Trial
    source: OnnxModel


def resolve_model(value: str | Path, model_dirs: Sequence[Path]) -> Path:
    """A model file, or the name of one in ``model_dirs`` (the user's first, then shipped)."""
    path = Path(value)
    if path.is_file():
        return path
    if path.suffix == "" and path.name == str(value):
        for folder in model_dirs:
            candidate = folder / f"{value}.onnx"
            if candidate.is_file():
                return candidate
    where = ", ".join(str(d) for d in model_dirs)
    raise AdaptError(f"--model {value}: no such model file, and no model of that name in "
                     f"{where}")


def calibration_trial(data: Path, trial_name: str | None) -> tuple[Dataset, Trial]:
    """The one trial to calibrate on: the file's only trial, or ``trial_name`` of an archive."""
    try:
        dataset = load_dataset(data)
    except NoCompleteRow as exc:
        raise AdaptError(f"{exc}: adapt needs a calibration trial recorded with the camera "
                         "(its joints x1..y5 are the ground truth)") from None
    except DatasetError as exc:
        raise AdaptError(str(exc)) from None
    trials = dataset.trials
    if trial_name is not None:
        matches = [t for t in trials if t.name == trial_name or Path(t.source).name ==
                   trial_name or Path(t.source).stem == trial_name]
        if not matches:
            raise AdaptError(f"--trial {trial_name}: not in {data} (its trials: "
                             f"{', '.join(t.name for t in trials[:12])}"
                             f"{', ...' if len(trials) > 12 else ''})")
        trial = matches[0]
    elif len(trials) != 1:
        raise AdaptError(f"{data} holds {len(trials)} trials; adapt calibrates on one: give "
                         f"--trial NAME (e.g. {trials[0].name}) or a single trial's CSV")
    else:
        trial = trials[0]
    if trial.rows < MIN_CALIBRATION_ROWS:
        raise AdaptError(f"{trial.name}: {trial.rows} rows with ground truth; a calibration "
                         f"trial needs at least {MIN_CALIBRATION_ROWS} (a bend over the range "
                         "with the camera on)")
    span = _trial_span(trial)
    flat = [k[:3] for k, v in span.items() if v < MIN_RFS_SPAN_ADC]
    if flat:
        raise AdaptError(f"{trial.name}: {' and '.join(flat)} move(s) less than "
                         f"{MIN_RFS_SPAN_ADC:g} ADC counts over the trial; a calibration trial "
                         "must bend the CDM both ways (the protocol's loop, best at section 5)")
    return dataset, trial


def _trial_span(trial: Trial) -> dict[str, float]:
    """How much of the sensors' range the trial covers (a flat-only trial fits no scale)."""
    x = trial.inputs
    return {"R_L_range_adc": float(np.ptp(x[:, 0])), "R_R_range_adc": float(np.ptp(x[:, 1]))}


def adapted_sidecar(source: OnnxModel, name: str, fit: MapFit, data: Dataset,
                    trial: Trial) -> dict[str, Any]:
    """The source's sidecar for the adapted graph: same I/O, normalisation and dataset; its
    test metrics dropped (they were the old unit's); the adaptation recorded."""
    raw: dict[str, Any] = json.loads(json.dumps(source.sidecar.raw))
    # The ablation networks are the source's files and know nothing of the new unit; the
    # baselines (fitted on the source's training trials) stay, for the same comparison.
    for key in ("onnx", "onnx_sha256", "onnx_bytes", "ablation_networks"):
        raw.pop(key, None)
    # A partner rule's distance is to a model of the old unit: the adapted one keeps only its
    # fixed radii (estimator.intervals.PartnerRadii).
    if isinstance(raw.get("intervals"), dict):
        raw["intervals"].pop("partner", None)
    raw["name"] = name
    raw["metrics"] = {}
    raw["created_at"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    raw["adaptation"] = {
        "method": "affine map of the two RFS inputs in front of the frozen network, least "
                  "squares on one calibration trial (cdmsense adapt)",
        "source_model": {"name": source.name, "path": str(source.path.resolve()),
                         "onnx_sha256": hashlib.sha256(source.path.read_bytes()).hexdigest(),
                         "variant": source.sidecar.variant},
        "calibration_trial": {"path": str(Path(trial.source)), "dataset": str(data.path),
                              "dataset_content_sha256": data.content_sha256,
                              "name": trial.name, "digest": trial.digest,
                              "section": trial.section, "rows": trial.rows,
                              **_trial_span(trial)},
        **fit.describe(),
    }
    return raw


def adapt_model(model_path: Path, data: Path, out_dir: Path, *, shipped_dirs: Sequence[Path],
                name: str | None = None, trial_name: str | None = None,
                space: MapSpace = "resistance", replace: bool = False,
                progress: Callable[[str], None] = lambda _: None) -> AdaptResult:
    """Fit the map on the calibration trial and install ``<model>-adapted`` into ``out_dir``."""
    from cdmsense.training.adapted_onnx import with_input_map

    if space not in MAP_SPACES:
        raise AdaptError(f"--space {space}: one of {', '.join(MAP_SPACES)}")
    try:
        source = OnnxModel(model_path)
    except ModelError as exc:
        raise AdaptError(str(exc)) from None
    out_dir = Path(out_dir)
    if any(out_dir.resolve() == Path(d).resolve() for d in shipped_dirs):
        raise AdaptError(f"--out {out_dir} is the shipped models' folder: an adapted model "
                         "goes into the data directory's models/ (or another folder)")
    name = name or f"{source.name}{ADAPTED_SUFFIX}"
    try:
        check_name(name)
    except ModelError as exc:
        raise AdaptError(str(exc)) from None
    if any((Path(d) / f"{name}.onnx").exists() for d in shipped_dirs):
        raise AdaptError(f"--name {name}: a shipped model has that name; the adapted one would "
                         "hide it (pick another name)")
    if (out_dir / f"{name}.onnx").exists() and not replace:
        raise AdaptError(f"{out_dir / (name + '.onnx')} exists; give --replace to overwrite it "
                         "or --name for another")
    dataset, trial = calibration_trial(data, trial_name)
    variant: Variant = "full" if source.sidecar.variant == "full" else "paper"
    x = inputs_of([trial])
    y = targets_of([trial], variant)
    progress(f"calibration trial {trial.name}: {trial.rows} rows at section {trial.section}; "
             f"fitting a {space}-space map of R_L, R_R in front of {source.name}")
    fit = fit_input_map(source.predict, x, y, space)
    progress(f"fit: mean joint error on the calibration trial {fit.mean_before_mm:.3f} mm "
             f"-> {fit.mean_after_mm:.3f} mm ({fit.evaluations} model evaluations, "
             f"{fit.seconds:.1f} s); scale {fit.map.scale[0]:.4f}, {fit.map.scale[1]:.4f}; "
             f"offset {fit.map.offset[0]:.4f}, {fit.map.offset[1]:.4f}")
    data_bytes = with_input_map(source.path.read_bytes(), fit.map)
    sidecar = adapted_sidecar(source, name, fit, dataset, trial)
    sidecar.update({"onnx": f"{name}.onnx",
                    "onnx_sha256": hashlib.sha256(data_bytes).hexdigest(),
                    "onnx_bytes": len(data_bytes)})
    try:
        path = install_model(Upload(name, data_bytes, json.dumps(sidecar).encode(), {}),
                             out_dir, replace=replace)
    except ModelError as exc:
        raise AdaptError(str(exc)) from None
    adapted = OnnxModel(path)
    diff = float(np.max(np.abs(adapted.predict(x) - source.predict(fit.map.apply(x)))))
    if not diff <= MAX_EXPORT_DIFF_MM:
        path.unlink(missing_ok=True)
        path.with_suffix(".json").unlink(missing_ok=True)
        raise AdaptError(f"the adapted graph differs from the fitted map by {diff:.3g} mm "
                         f"(limit {MAX_EXPORT_DIFF_MM} mm); nothing kept")
    progress(f"wrote {path} (graph matches the fit within {diff:.2g} mm)")
    return AdaptResult(path, fit, trial, source)
