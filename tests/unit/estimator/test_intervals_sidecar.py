"""A model's calibrated intervals: sidecar round trip, the estimator's r90_mm, the stream's key."""

from __future__ import annotations

import asyncio
import json
import logging
from pathlib import Path
from typing import Any

import pytest

from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM
from cdmsense.estimator import Estimator
from cdmsense.estimator.intervals import INTERVALS_FORMAT, radii_of
from cdmsense.shape import ShapeStream
from support.onnx_models import ModelFactory
from support.shape_doubles import MM_PER_COUNT, FakeRig, sample

RADII = [0.2, 0.4, 0.8, 1.6, 3.2]


def block(radii: list[Any] | None = None, **over: Any) -> dict[str, Any]:
    return {"format": INTERVALS_FORMAT, "level": 0.9, "radius_mm": radii or RADII, **over}


def with_intervals(path: Path, intervals: Any) -> Path:
    sidecar = path.with_suffix(".json")
    raw = json.loads(sidecar.read_text())
    raw["intervals"] = intervals
    sidecar.write_text(json.dumps(raw))
    return path


def test_the_sidecar_block_round_trips() -> None:
    assert radii_of({"intervals": block()}) == tuple(RADII)
    assert radii_of({"intervals": block([None, 1.0, None, None, 2.0])}) == (
        None, 1.0, None, None, 2.0)
    assert radii_of({}) is None


@pytest.mark.parametrize("bad", [
    block(level=0.8), block(format="other/1"), block([1.0, 2.0]), block([1, 2, 3, 4, -1]),
    block([1, 2, 3, 4, "x"]), block([None] * 5), {"radius_mm": RADII}, "not a block",
])
def test_a_broken_block_means_no_intervals_not_a_broken_model(
        bad: Any, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert radii_of({"intervals": bad}, "m") is None


@pytest.mark.parametrize("variant", ["paper", "full"])
def test_estimates_carry_their_joints_radius(make_model: ModelFactory, tmp_path: Path,
                                             variant: str) -> None:
    path = with_intervals(make_model("cal", variant), block())
    est = Estimator([tmp_path], active="cal")
    got = est.predict(500.0, 510.0, 50.0, 50.0, section=3)
    if variant == "full":
        assert [j.r90_mm for j in got.joints] == RADII
        assert got.r90_mm == dict(enumerate(RADII, start=1))
    else:
        assert [(j.n, j.r90_mm) for j in got.joints] == [(3, 0.8)]
    assert path.exists()


def test_without_a_calibration_estimates_have_no_radius(make_model: ModelFactory,
                                                        tmp_path: Path) -> None:
    make_model("plain", "full")
    with_intervals(make_model("broken", "full"), block(level="ninety"))
    for name in ("plain", "broken"):
        got = Estimator([tmp_path], active=name).predict(500.0, 510.0, 50.0, 50.0, section=1)
        assert all(j.r90_mm is None for j in got.joints) and got.r90_mm == {}


def test_without_a_camera_the_full_shape_model_is_preferred(make_model: ModelFactory,
                                                            tmp_path: Path) -> None:
    from cdmsense.estimator.estimator import PREFERRED_WITHOUT_CAMERA

    make_model("fast", "paper")
    make_model("full", "full")
    assert Estimator([tmp_path]).active_name == "fast"
    assert Estimator([tmp_path], preferred=PREFERRED_WITHOUT_CAMERA).active_name == "full"
    assert PREFERRED_WITHOUT_CAMERA[0] == "depth"  # when there is one: it answers at any depth


async def frame_joints(estimator: Estimator) -> list[dict[str, Any]]:
    rig = FakeRig()
    stream = ShapeStream(rig, mm_per_count=MM_PER_COUNT,
                         section_depths_mm=DEFAULT_SECTION_DEPTHS_MM, estimator=estimator)
    with stream.subscribe(maxsize=4) as sub:
        task = asyncio.create_task(stream.run())
        try:
            await asyncio.sleep(0)
            rig.samples.publish(sample(1, section=2))
            frame = await asyncio.wait_for(sub.get(), 5.0)
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
    joints: list[dict[str, Any]] = json.loads(frame.text)["joints"]
    return joints


async def test_frames_carry_r90_mm_only_with_a_calibration(make_model: ModelFactory,
                                                           tmp_path: Path) -> None:
    with_intervals(make_model("cal", "full"), block())
    make_model("plain", "full")
    calibrated = await frame_joints(Estimator([tmp_path], active="cal"))
    assert [j["r90_mm"] for j in calibrated] == RADII
    plain = await frame_joints(Estimator([tmp_path], active="plain"))
    assert len(plain) == 5 and all("r90_mm" not in j for j in plain)
