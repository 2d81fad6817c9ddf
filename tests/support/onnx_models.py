"""Tiny ONNX models built with onnx.helper (no torch): a linear map with a known answer.

Shared by the estimator's tests (their ``make_model`` fixture is in their conftest)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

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
