"""Averaging a step's serial samples and camera frames into one row."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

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
    """Check a camera observation's shape; a malformed one is kept as a flagged row."""
    joints_raw = obs.joints_mm
    flag = f"{FLAG_CAMERA_PREFIX}{obs.flag}" if obs.flag else ""
    joints: tuple[tuple[float, float], ...] | None = None
    if joints_raw is not None:
        pairs = [tuple(float(v) for v in xy) for xy in joints_raw]
        if len(pairs) == JOINTS and all(len(xy) == 2 for xy in pairs):
            joints = tuple((xy[0], xy[1]) for xy in pairs)
        else:
            flag = flag or f"{FLAG_CAMERA_PREFIX}malformed"
    spread: tuple[float, ...] | None = None
    if obs.spread_mm is not None and joints is not None:
        values = tuple(float(v) for v in obs.spread_mm)
        spread = values if len(values) == JOINTS else None
    if joints is None and not flag:
        flag = f"{FLAG_CAMERA_PREFIX}no joints"
    return GroundTruth(joints, spread, int(obs.n_frames), flag)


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
