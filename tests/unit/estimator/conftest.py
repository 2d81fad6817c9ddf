"""The estimator tests' fixture: tiny ONNX models written with a sidecar (support.onnx_models)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from cdmsense.training.export import sidecar_io, write_model
from support.onnx_models import ModelFactory, linear_onnx


@pytest.fixture
def make_model(tmp_path: Path) -> ModelFactory:
    def make(name: str = "m", variant: str = "paper", *, folder: Path | None = None,
             data: bytes | None = None, sidecar: dict[str, Any] | None = None,
             scale: float = 1.0) -> Path:
        outputs = 10 if variant == "full" else 2
        blob = data if data is not None else linear_onnx(outputs, scale=scale)
        meta = sidecar if sidecar is not None else {
            "variant": variant, **sidecar_io(variant),
            "architecture": {"width": 0, "precision": "fp32", "parameters": 4 * outputs},
            "metrics": {"test": {"mean_mm": [0.1] * 5, "se_mm": [0.01] * 5,
                                 "total_mean_mm": 0.1, "total_se_mm": 0.01, "r2": 0.999}},
            "dataset": {"source": "test", "path": "-", "manifest_sha256": None}}
        return write_model(folder or tmp_path, name, blob, meta)

    return make
