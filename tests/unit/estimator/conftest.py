"""Tiny ONNX models built with onnx.helper (no torch): a linear map with a known answer."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from cdmsense.training.export import sidecar_io, write_model  # noqa: E402

ModelFactory = Callable[..., Path]


def linear_onnx(outputs: int, *, input_name: str = "rfs_encoders",
                output_name: str = "joints_mm", scale: float = 1.0) -> bytes:
    """joints = x @ W with W[i, j] = scale * (i + 1) when j % 4 == i (so y = scale·feature)."""
    w = np.zeros((4, outputs), dtype=np.float32)
    for j in range(outputs):
        w[j % 4, j] = scale * (j % 4 + 1)
    graph = helper.make_graph(
        [helper.make_node("MatMul", [input_name, "W"], [output_name])], "linear",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, ["batch", 4])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, ["batch", outputs])],
        [numpy_helper.from_array(w, "W")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return bytes(model.SerializeToString())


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
