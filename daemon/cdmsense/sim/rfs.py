"""The resistive flex sensor (FS-L-095) in a wall channel, its divider and the ADC.

A flex sensor's carbon ink cracks open when the ink side is stretched: bending toward the sensor's
own side (the side its channel is on) raises the resistance a lot, bending the other way barely
changes it. Only the part of the ACTIVE length that lies inside the CDM bends: with the sensor tip
at arc length ``depth`` the active region is ``[depth - active_length, depth]`` clipped to the
CDM, and the sensor integrates the notch bends inside it (partial notches count by overlap).

Static response, with ``φ+`` the bend toward its side and ``φ-`` away from it (rad, after a small
play operator for the sensor's own hysteresis)::

    R = R_flat (1 + a φ+ + b φ+² + c φ-)

On top, a share of every change arrives slowly (creep: first-order relaxation with a time
constant of seconds), which is why the rig averages after settling. The sensor sits at the
bottom of a divider with a fixed resistor to the supply, so ``adc = max · R / (R + R_div)``
(flat ≈ 512, rising with bend); each ADC read adds Gaussian noise and rounds to an integer, and
the firmware averages ``oversample`` reads, so samples carry decimals. Pure numpy, no asyncio.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

from cdmsense.sim.params import TwinParams

SensorSide = Literal["L", "R"]

# Left channel at +y: positive (A) bending is toward the left sensor's side.
SIDE_SIGN: dict[SensorSide, float] = {"L": 1.0, "R": -1.0}


def active_region_mm(depth_mm: float, params: TwinParams) -> tuple[float, float]:
    """Arc interval of the CDM the active length covers with the sensor tip at ``depth_mm``."""
    end = min(max(depth_mm, 0.0), params.cdm_length_mm)
    start = max(0.0, depth_mm - params.rfs_active_length_mm)
    return (start, max(start, end))


def bend_exposure_rad(
    notch_bend_rad: npt.NDArray[np.float64], side: SensorSide
) -> tuple[float, float]:
    """``(toward its own side, away from it)`` total bend of the covered notches, both >= 0."""
    signed = SIDE_SIGN[side] * notch_bend_rad
    return (float(np.clip(signed, 0.0, None).sum()), float(np.clip(-signed, 0.0, None).sum()))


def static_resistance_ohm(own_rad: float, other_rad: float, params: TwinParams) -> float:
    """Resistance of the sensor with the given exposures, before creep and noise."""
    rel = (
        params.rfs_own_gain_per_rad * own_rad
        + params.rfs_own_quad_per_rad2 * own_rad * own_rad
        + params.rfs_other_gain_per_rad * other_rad
    )
    return params.rfs_flat_ohm * (1.0 + rel)


def divider_adc(resistance_ohm: float, params: TwinParams) -> float:
    """Noise-free ADC value (0..adc_max) of the divider with the sensor at the bottom."""
    return params.adc_max * resistance_ohm / (resistance_ohm + params.divider_ohm)


def adc_to_resistance_ohm(adc: float, params: TwinParams) -> float:
    """Invert the divider: the sensor resistance an ADC value stands for."""
    ratio = min(max(adc, 0.0), params.adc_max - 1e-9) / params.adc_max
    return params.divider_ohm * ratio / (1.0 - ratio)


class RfsChannel:
    """One sensor's slow state: its hysteresis play and its creep lag."""

    def __init__(self, side: SensorSide, params: TwinParams) -> None:
        self.side: SensorSide = side
        self._p = params
        self._own = 0.0
        self._other = 0.0
        self._static_ohm = params.rfs_flat_ohm
        self._lag_ohm = params.rfs_flat_ohm

    def update(self, own_rad: float, other_rad: float, dt_s: float) -> None:
        """Take the exposures (toward / away from its side, see :func:`bend_exposure_rad`),
        then let the creep relax for ``dt_s`` seconds."""
        own, other = own_rad, other_rad
        h = self._p.rfs_hysteresis_rad
        self._own = min(max(self._own, own - h), own + h)
        self._other = min(max(self._other, other - h), other + h)
        self._static_ohm = static_resistance_ohm(
            max(0.0, self._own), max(0.0, self._other), self._p
        )
        if dt_s > 0:
            keep = math.exp(-dt_s / self._p.rfs_creep_tau_s)
            self._lag_ohm = self._static_ohm + (self._lag_ohm - self._static_ohm) * keep

    @property
    def resistance_ohm(self) -> float:
        """The true resistance now: the fast part plus the creeping share lagging behind."""
        c = self._p.rfs_creep_fraction
        return (1.0 - c) * self._static_ohm + c * self._lag_ohm

    @property
    def settled_resistance_ohm(self) -> float:
        """The resistance the sensor will reach if nothing changes (creep fully relaxed)."""
        return self._static_ohm

    def read_adc(self, noise_lsb: Sequence[float], gain: float = 1.0) -> float:
        """One oversampled sample: the mean of noisy, integer ADC reads, one per noise value.

        ``gain`` multiplies the resistance first (a baseline offset or drift; 1 = none).
        """
        clean = divider_adc(self.resistance_ohm * gain, self._p)
        top = self._p.adc_max
        total = sum(min(max(round(clean + n), 0), top) for n in noise_lsb)
        return total / len(noise_lsb)
