"""What the shape stream needs of the rig, the estimator and the camera, as small protocols.

The stream imports no device class: :class:`~cdmsense.rig.link.RigLink` satisfies
:class:`SampleSource`; the estimator and the camera satisfy :class:`JointEstimator` and
:class:`TruthCamera` (or are adapted to them where the service wires the stream).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from cdmsense.protocol import Sample


class SampleSubscription(Protocol):
    """A bounded subscription to serial samples; close it in ``finally``."""

    async def get(self) -> Sample: ...

    def close(self) -> None: ...


class SampleSource(Protocol):
    def subscribe_samples(self, maxsize: int = 1024) -> SampleSubscription: ...


class Prediction(Protocol):
    """One answer of the estimator (``cdmsense.estimator.Estimate`` satisfies it)."""

    @property
    def joints_mm(self) -> Mapping[int, tuple[float, float]]:
        """``{joint: (x, y)}`` mm: the joint at the section (the paper's model), or all five
        (a full-shape model)."""
        ...

    @property
    def latency_us(self) -> float: ...

    @property
    def r90_mm(self) -> Mapping[int, float]:
        """``{joint: radius}`` mm of the calibrated 90 % interval; empty without one."""
        ...


class JointEstimator(Protocol):
    """The calibration network: sensor readings in, joint estimate(s) out. ``predict`` raises
    when no model is loaded; the stream then has no estimate (the camera stays truth).

    ``any_depth``: the active model takes the depth as an input, so it answers at every depth
    (not only at a section). ``note_seq`` is told the ``seq`` of each sample before its
    ``predict``, so a model with a history can reset on a gap (a stateless one ignores it)."""

    @property
    def any_depth(self) -> bool: ...

    def note_seq(self, seq: int) -> None: ...

    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float,
                section: int) -> Prediction: ...


class MarkerTruth(Protocol):
    """One camera observation (``cdmsense.vision.MarkerObservation`` satisfies it)."""

    @property
    def frame_seq(self) -> int: ...

    @property
    def joints_mm(self) -> Sequence[Sequence[float]] | Any | None: ...


class TruthCamera(Protocol):
    """The camera task (``cdmsense.camera.CameraTask`` satisfies it): the newest observation."""

    @property
    def latest(self) -> MarkerTruth | None: ...
