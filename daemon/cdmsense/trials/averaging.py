"""Averaging a step's serial samples and camera frames into one row."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cdmsense.protocol import Sample
from cdmsense.store.records import (
    FLAG_CAMERA_PREFIX,
    FLAG_ESTOP_SEEN,
    FLAG_FEW_SAMPLES,
    FLAG_NO_CAMERA,
    JOINTS,
    TrialRow,
)
from cdmsense.trials.ports import JointObservation
from cdmsense.trials.spec import Step

FLAG_FRAMES_OFF = "frames_off"  # frames_per_step was 0: no ground truth was asked for


@dataclass(frozen=True, slots=True)
class SampleAverage:
    """The mean and (sample) standard deviation of each serial channel over one step."""

    n: int
    e_l_mm: float
    e_r_mm: float
    r_l: float
    r_r: float
    e_l_sd_mm: float
    e_r_sd_mm: float
    r_l_sd: float
    r_r_sd: float
    estop_seen: bool = False


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for one value, NaN for none)."""
    n = len(values)
    if n == 0:
        return math.nan, math.nan
    mean = math.fsum(values) / n
    if n == 1:
        return mean, 0.0
    var = math.fsum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var)


def average_samples(samples: Sequence[Sample], mm_per_count: float) -> SampleAverage:
    """Average samples; encoder counts become millimetres through ``mm_per_count``."""
    el, el_sd = mean_sd([s.el * mm_per_count for s in samples])
    er, er_sd = mean_sd([s.er * mm_per_count for s in samples])
    rl, rl_sd = mean_sd([s.rl for s in samples])
    rr, rr_sd = mean_sd([s.rr for s in samples])
    return SampleAverage(
        n=len(samples), e_l_mm=el, e_r_mm=er, r_l=rl, r_r=rr, e_l_sd_mm=el_sd,
        e_r_sd_mm=er_sd, r_l_sd=rl_sd, r_r_sd=rr_sd,
        estop_seen=any(s.estopped for s in samples),
    )


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """A step's camera result, reduced to what a row stores."""

    joints_mm: tuple[tuple[float, float], ...] | None
    joint_sd_mm: tuple[float, ...] | None
    n_frames: int
    flag: str  # "" when good; otherwise a row flag


NO_CAMERA = GroundTruth(None, None, 0, FLAG_NO_CAMERA)
FRAMES_OFF = GroundTruth(None, None, 0, FLAG_FRAMES_OFF)


def ground_truth(obs: JointObservation) -> GroundTruth:
    """Reduce a camera average to a row's joints and per-joint spreads, flagged as needed.

    A joint's spread is the root of the sum of its x and y variances. Fewer good frames than
    requested keeps the average and flags the row; none good leaves the row without joints.
    """
    flag = ""
    if obs.count < obs.requested:
        why = ",".join(obs.flag_reasons) or "timeout"
        flag = f"{FLAG_CAMERA_PREFIX}{obs.count}/{obs.requested} good frames ({why})"
    joints: tuple[tuple[float, float], ...] | None = None
    spread: tuple[float, ...] | None = None
    raw = obs.joints_mm
    if raw is not None and obs.count > 0:
        arr = np.asarray(raw, dtype=np.float64)
        if arr.shape == (JOINTS, 2) and bool(np.isfinite(arr).all()):
            joints = tuple((float(x), float(y)) for x, y in arr)
            std = obs.std_mm
            if std is not None and np.shape(std) == (JOINTS, 2):
                sd = np.sqrt(np.sum(np.square(np.asarray(std, dtype=np.float64)), axis=1))
                spread = tuple(float(v) for v in sd)
        else:
            flag = f"{FLAG_CAMERA_PREFIX}malformed joints {arr.shape}"
    if joints is None and not flag:
        flag = f"{FLAG_CAMERA_PREFIX}no good frame"
    return GroundTruth(joints, spread, int(obs.count), flag)


def build_row(
    trial_id: int,
    step: Step,
    samples: SampleAverage,
    truth: GroundTruth,
    *,
    t_s: float,
    wall_time_s: float,
    samples_wanted: int,
) -> TrialRow:
    flags: list[str] = []
    if truth.flag:
        flags.append(truth.flag)
    if samples.n < samples_wanted:
        flags.append(FLAG_FEW_SAMPLES)
    if samples.estop_seen:
        flags.append(FLAG_ESTOP_SEEN)
    return TrialRow(
        trial_id=trial_id, index=step.index, phase=step.phase, direction=step.direction,
        commanded_steps=step.target_steps, t_s=t_s, wall_time_s=wall_time_s,
        e_l_mm=samples.e_l_mm, e_r_mm=samples.e_r_mm, r_l=samples.r_l, r_r=samples.r_r,
        n_samples=samples.n, e_l_sd_mm=samples.e_l_sd_mm, e_r_sd_mm=samples.e_r_sd_mm,
        r_l_sd=samples.r_l_sd, r_r_sd=samples.r_r_sd, joints_mm=truth.joints_mm,
        joint_sd_mm=truth.joint_sd_mm, n_frames=truth.n_frames, flags=tuple(flags),
    )
