"""Doubles for the shape stream's ports (a scripted rig, estimator and camera: no I/O)."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cdmsense.bus import Broadcast, Subscription
from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM
from cdmsense.protocol import Sample


@dataclass(frozen=True)
class Prediction:
    """What an estimator answers (as ``cdmsense.estimator.Estimate`` does)."""

    joints_mm: Mapping[int, tuple[float, float]]
    latency_us: float
    r90_mm: Mapping[int, float] = field(default_factory=dict)


MM_PER_COUNT = 0.02


class FakeRig:
    def __init__(self) -> None:
        self.samples: Broadcast[Sample] = Broadcast()

    def subscribe_samples(self, maxsize: int = 1024) -> Subscription[Sample]:
        return self.samples.subscribe(maxsize)


def sample(seq: int, section: int = 1, rl: float = 500.0) -> Sample:
    counts = round(DEFAULT_SECTION_DEPTHS_MM[section - 1] / MM_PER_COUNT)
    return Sample(seq=seq, t_ms=seq * 50, rl=rl, rr=510.0, el=counts, er=counts, ma=100, mb=0)


class Stateless:
    """What every estimator answers beside ``predict``: a model of the sections only (no depth
    input), with no history to tell the samples' seqs."""

    any_depth = False

    def note_seq(self, seq: int) -> None:
        pass


class PaperModel(Stateless):
    """The joint at the sensors' section: (20 k, rl / 100)."""

    def __init__(self, cost_us: float = 0.0) -> None:
        self.calls: list[tuple[float, float, float, float, int]] = []
        self.cost_us = cost_us
        self.loaded = True

    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float, section: int) -> Any:
        if not self.loaded:
            raise LookupError("no model loaded")
        self.calls.append((rl, rr, el_mm, er_mm, section))
        if self.cost_us:
            end = time.perf_counter() + self.cost_us * 1e-6
            while time.perf_counter() < end:
                pass
        return Prediction({section: (20.0 * section, rl / 100.0)}, self.cost_us)


class FullShapeModel(Stateless):
    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float, section: int) -> Any:
        return Prediction({n: (20.0 * n, float(n)) for n in range(1, 6)}, 1.0)


@dataclass
class Observation:
    frame_seq: int
    joints_mm: Any


@dataclass
class FakeCamera:
    latest: Observation | None = None
    seq: int = field(default=0)

    def show(self, joints: Any) -> None:
        self.seq += 1
        self.latest = Observation(self.seq, joints)


CAMERA_JOINTS = np.array([[19.0, 0.0], [39.0, 1.0], [59.0, 3.0], [78.0, 6.0], [96.0, 10.0]])
