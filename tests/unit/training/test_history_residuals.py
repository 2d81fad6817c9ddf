"""The residual analysis (training/history_residuals.py) tells apart, on synthetic trials, an
error that is one offset per trial (no history can see it) from one that follows the direction
of motion (a history can), and its descriptors look only at the past."""

from __future__ import annotations

import numpy as np

from cdmsense.training.dataset import Trial
from cdmsense.training.history_residuals import analyse, past_descriptors


def triangle_trial(k: int, rows: int = 120) -> Trial:
    """Bend up and down twice: E_R - E_L a triangle wave; the joint's x follows it."""
    t = np.arange(rows)
    u = 10.0 * (1.0 - np.abs((t % 60) - 30.0) / 30.0)
    el, er = 37.32 - u / 2.0, 37.32 + u / 2.0
    inputs = np.stack([512.0 + 3.0 * u, 512.0 - 3.0 * u, el, er], axis=1)
    joints = np.zeros((rows, 5, 2))
    joints[:, 1, 0] = u
    phase = tuple("bend" if d >= 0 else "straighten" for d in np.gradient(u))
    return Trial(name=f"t{k}", source="synthetic", section=2, section_source="manifest",
                 inputs=inputs, joints_mm=joints, index=t.astype(np.int64), phase=phase)


def truth(t: Trial) -> np.ndarray:
    return np.asarray(t.joints_mm[:, 1, :])


def test_descriptors_are_causal() -> None:
    x = triangle_trial(0).inputs
    d = past_descriptors(x)
    y = x.copy()
    y[70:, 3] += 5.0  # change the future
    np.testing.assert_array_equal(past_descriptors(y)[:70], d[:70])
    assert set(np.unique(d[1:, 0])) <= {-1.0, 0.0, 1.0}
    assert d[10, 0] == 1.0 and d[40, 0] == -1.0  # rising, then falling


def test_a_per_trial_offset_is_not_history_predictable() -> None:
    trials = [triangle_trial(k) for k in range(8)]
    offsets = np.random.default_rng(0).normal(0.0, 0.5, (8, 2))

    def predict(t: Trial) -> np.ndarray:
        return truth(t) + offsets[int(t.name[1:])]

    s = analyse(trials, predict, "offset")["by_class"]["all"]
    assert s["share_trial_offset"] > 0.99
    assert s["share_history_predictable"] < 0.2


def test_a_direction_dependent_error_is_history_predictable() -> None:
    trials = [triangle_trial(k) for k in range(8)]

    def predict(t: Trial) -> np.ndarray:
        falling = np.gradient(t.inputs[:, 3] - t.inputs[:, 2]) < 0
        return truth(t) + np.where(falling, 0.4, -0.4)[:, None] * np.array([1.0, 0.0])

    a = analyse(trials, predict, "hysteresis")
    s = a["by_class"]["all"]
    assert s["share_history_predictable"] > 0.8
    assert s["share_trial_offset"] < 0.2
    by_dir = {b["bin"]: b for b in a["by_direction"]}
    assert by_dir["falling (straightening)"]["signed_along_bend_mm"] > 0.3
    assert by_dir["rising (bending)"]["signed_along_bend_mm"] < -0.3
