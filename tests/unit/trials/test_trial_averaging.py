"""Averaging samples and camera frames into a row."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from cdmsense.protocol import FLAG_ESTOP, Sample
from cdmsense.trials.averaging import (
    FRAMES_OFF,
    NO_CAMERA,
    average_samples,
    build_row,
    ground_truth,
    mean_sd,
)
from cdmsense.trials.spec import Step


def _sample(seq: int, rl: float, rr: float, el: int, er: int, flags: int = 0) -> Sample:
    return Sample(seq, seq * 50, rl, rr, el, er, 100, 0, flags)


def test_mean_and_sample_spread() -> None:
    assert mean_sd([]) == pytest.approx((math.nan, math.nan), nan_ok=True)
    assert mean_sd([3.0]) == (3.0, 0.0)
    mean, sd = mean_sd([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5
    assert sd == pytest.approx(float(np.std([1, 2, 3, 4], ddof=1)))


def test_encoders_become_millimetres() -> None:
    samples = [_sample(0, 500.0, 600.0, 1000, 2000), _sample(1, 502.0, 598.0, 1010, 1990)]
    avg = average_samples(samples, mm_per_count=0.02)
    assert avg.n == 2
    assert avg.e_l_mm == pytest.approx(20.1)
    assert avg.e_r_mm == pytest.approx(39.9)
    assert avg.r_l == pytest.approx(501.0) and avg.r_r == pytest.approx(599.0)
    assert avg.e_l_sd_mm == pytest.approx(float(np.std([20.0, 20.2], ddof=1)))
    assert avg.r_l_sd == pytest.approx(float(np.std([500, 502], ddof=1)))
    assert not avg.estop_seen
    assert average_samples([_sample(0, 1, 1, 1, 1, FLAG_ESTOP)], 0.02).estop_seen


@dataclass(frozen=True)
class _Average:
    joints_mm: NDArray[np.float64] | None
    std_mm: NDArray[np.float64] | None
    count: int
    requested: int
    flagged: int = 0
    flag_reasons: tuple[str, ...] = ()


def test_camera_average_becomes_joints_and_per_joint_spread() -> None:
    joints = np.arange(10, dtype=np.float64).reshape(5, 2)
    std = np.full((5, 2), 3.0)
    truth = ground_truth(_Average(joints, std, 5, 5))
    assert truth.flag == ""
    assert truth.joints_mm == ((0.0, 1.0), (2.0, 3.0), (4.0, 5.0), (6.0, 7.0), (8.0, 9.0))
    assert truth.joint_sd_mm == pytest.approx((math.sqrt(18.0),) * 5)
    assert truth.n_frames == 5


def test_flagged_or_missing_frames_keep_the_row_and_mark_it() -> None:
    joints = np.zeros((5, 2))
    partial = ground_truth(_Average(joints, joints, 3, 5, 2, ("blue pair not found",)))
    assert partial.joints_mm is not None
    assert partial.flag == "camera:3/5 good frames (blue pair not found)"
    none = ground_truth(_Average(None, None, 0, 5, 5, ("marker count 4",)))
    assert none.joints_mm is None and none.flag.startswith("camera:0/5")
    bad = ground_truth(_Average(np.zeros((4, 2)), None, 5, 5))
    assert bad.joints_mm is None and "malformed" in bad.flag


def test_build_row_carries_flags() -> None:
    step = Step(7, "positive", "bend", "A", 70)
    avg = average_samples([_sample(0, 1, 2, 3, 4)], 0.02)
    row = build_row(1, step, avg, NO_CAMERA, t_s=1.5, wall_time_s=0.0, samples_wanted=10)
    assert (row.index, row.commanded_steps, row.phase, row.direction) == (7, 70, "bend",
                                                                           "positive")
    assert row.flags == ("no_camera", "few_samples")
    assert not row.has_ground_truth
    row = build_row(1, step, avg, FRAMES_OFF, t_s=1.5, wall_time_s=0.0, samples_wanted=1)
    assert row.flags == ("frames_off",)
