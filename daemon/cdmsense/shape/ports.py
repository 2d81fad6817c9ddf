"""What the shape stream needs of the rig, the estimator and the camera, as small protocols.

The stream imports no device class: :class:`~cdmsense.rig.link.RigLink` satisfies
:class:`SampleSource`; the estimator and the camera satisfy :class:`JointEstimator` and
:class:`TruthCamera` (or are adapted to them where the service wires the stream).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from cdmsense.protocol import Sample


class SampleSubscription(Protocol):
    """A bounded subscription to serial samples; close it in ``finally``."""

    async def get(self) -> Sample: ...

    def close(self) -> None: ...


class SampleSource(Protocol):
    def subscribe_samples(self, maxsize: int = 1024) -> SampleSubscription: ...


class JointEstimator(Protocol):
    """The calibration network: sensor readings in, joint estimate(s) out.

    ``predict`` returns the joint at ``section`` as ``(x, y)`` mm (the paper's model: one joint
    per sample), or all five as a ``(5, 2)`` array (a full-shape model); see
    :func:`cdmsense.shape.estimates.joints_from_prediction` for every accepted form. It raises
    when no model is loaded; the stream then falls back to the camera.
    """

    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float, section: int) -> Any: ...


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
