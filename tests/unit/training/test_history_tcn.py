"""The causal TCN (training/history_tcn.py): its windows see only the past, and the exported
streaming graph, fed one reading at a time with its receptive-field buffer carried in
``state_in``/``state_out``, equals the windowed torch model over the whole sequence; a zero
state (a reset) starts the history afresh."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cdmsense.estimator import Estimator  # noqa: E402
from cdmsense.estimator.state import HistoryOnnxModel  # noqa: E402
from cdmsense.training.dataset import load_dataset, split_by_trial  # noqa: E402
from cdmsense.training.history import HISTORY_CONFIG  # noqa: E402
from cdmsense.training.history_tcn import (  # noqa: E402
    WINDOW,
    fit_tcn,
    state_width,
    tcn_predict,
    windows,
    write_tcn_model,
)


def test_windows_are_causal_and_padded_with_the_first_row() -> None:
    x = np.arange(40, dtype=np.float64).reshape(10, 4)
    w = windows(x)
    assert w.shape == (10, WINDOW, 4)
    np.testing.assert_array_equal(w[:, -1], x)  # each window ends at its own row
    np.testing.assert_array_equal(w[0], np.repeat(x[:1], WINDOW, axis=0))
    np.testing.assert_array_equal(w[9], x[10 - WINDOW:])
    # changing a later row changes no earlier window
    y = x.copy()
    y[6] += 100.0
    np.testing.assert_array_equal(windows(y)[:6], w[:6])


@pytest.fixture(scope="module")
def tcn_model(small_archive: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    data = load_dataset(small_archive)
    cfg = replace(HISTORY_CONFIG, width=16, batch_size=128)
    split = split_by_trial(data.trials, 0, validation_fraction=0.2, test_fraction=0.2)
    tr, va, te = (data.subset(split.train), data.subset(split.validation),
                  data.subset(split.test))
    fitted = fit_tcn(tr, va, cfg, epochs=2, channels=8)
    out = tmp_path_factory.mktemp("tcn")
    path, sidecar = write_tcn_model(fitted, out, "tcn", data, split, te)
    return path, sidecar, fitted, data


def test_onnx_step_by_step_equals_the_windowed_torch_model(tcn_model: Any) -> None:
    path, sidecar, fitted, data = tcn_model
    assert sidecar["state"]["width"] == state_width() == 1 + 4 * (WINDOW - 1)
    assert sidecar["metrics"]["export_max_abs_diff_mm"] <= 1e-3
    trial = data.trials[2]
    model = HistoryOnnxModel(path)
    streamed = model.predict_sequence(trial.inputs)
    np.testing.assert_allclose(streamed, tcn_predict(fitted)(trial), atol=1e-3)
    # the buffer matters: the same readings in another order give other answers
    shuffled = model.predict_sequence(trial.inputs[::-1])[::-1]
    assert np.max(np.abs(shuffled - streamed)) > 1e-3


def test_a_reset_starts_the_buffer_afresh(tcn_model: Any) -> None:
    path, _, fitted, data = tcn_model
    model = HistoryOnnxModel(path)
    for row in data.trials[0].inputs[:30]:  # some other history first (one state kept)
        model.predict_one(*map(float, row))
    assert np.any(model.state != 0.0)
    model.reset()
    assert np.all(model.state == 0.0)
    x = data.trials[1].inputs[0]
    first = model.predict_one(*map(float, x))  # no history: the buffer is this reading
    np.testing.assert_allclose(np.asarray(first, dtype=np.float64),
                               tcn_predict(fitted)(data.trials[1])[0], atol=1e-3)
    for _ in range(model.stride - 2):  # the reset also restarted the stride's count
        model.predict_one(*map(float, x))
    assert np.all(model.state == 0.0)
    model.predict_one(*map(float, x))
    np.testing.assert_allclose(model.state[0, 1:].reshape(WINDOW - 1, 4),
                               np.repeat(x[None], WINDOW - 1, axis=0), atol=1e-3)


def test_the_estimator_streams_it_and_resets_it_on_a_seq_gap(tcn_model: Any) -> None:
    path, _, _, data = tcn_model
    est = Estimator([path.parent], active=path)
    x = data.trials[1].inputs[:12]
    for seq, row in enumerate(x, start=1):
        est.note_seq(seq)
        e = est.predict(*map(float, row), 3)
        assert e.model == "tcn" and len(e.joints) == 1
    est.note_seq(100)  # a gap: the history is forgotten
    assert est.status()["history_resets"]["gap"] == 1


def test_the_daemon_keeps_the_buffer_every_stride_samples(tcn_model: Any) -> None:
    """Fed per sample, the buffer advances once per ``stride_samples`` (one training row's time),
    and the estimate between two kept states sees the kept buffer plus the current sample."""
    path, sidecar, fitted, data = tcn_model
    assert sidecar["state"]["stride_samples"] == 20
    model = HistoryOnnxModel(path)
    assert model.stride == 20
    rows = data.trials[1].inputs[:3]
    for _ in range(19):  # 19 samples of the first reading: nothing kept yet
        model.predict_one(*map(float, rows[0]))
    assert np.all(model.state == 0.0)
    model.predict_one(*map(float, rows[0]))  # the 20th: kept
    kept = model.state[0, 1:].reshape(WINDOW - 1, 4)
    np.testing.assert_allclose(kept, np.repeat(rows[:1], WINDOW - 1, axis=0), atol=1e-3)
    # the next sample is estimated on [kept buffer, current] = the row windows' second row
    got = model.predict_one(*map(float, rows[1]))
    want = tcn_predict(fitted)(data.trials[1])[1]
    np.testing.assert_allclose(np.asarray(got, dtype=np.float64), want, atol=1e-3)
    # over rows (predict_sequence) every row is kept, whatever the stride
    np.testing.assert_allclose(model.predict_sequence(rows), tcn_predict(fitted)(
        data.trials[1])[:3], atol=1e-3)
    assert model.stride == 20
