"""Issue 14 on the issue-15 seams: the shape stream reads the estimator and the scan mode through
precise protocols, never by probing them at run time (``getattr``/``hasattr``, runtime-checkable
protocols) and never through an ``Any``."""

from __future__ import annotations

import ast
import asyncio
import inspect
import typing
from pathlib import Path

import numpy as np

import cdmsense.shape as shape_package
from cdmsense.config import DEFAULT_SECTION_DEPTHS_MM
from cdmsense.estop import LatchEvent
from cdmsense.protocol import Sample
from cdmsense.shape import ShapeStream
from cdmsense.shape.ports import JointEstimator, Prediction
from cdmsense.shape.scan_mode import ScanMode, ScanStatus
from cdmsense.shape.stream import ScanFeed
from support.shape_doubles import MM_PER_COUNT, FakeRig, PaperModel, sample
from support.shape_doubles import Prediction as FakePrediction

SHAPE_DIR = Path(shape_package.__file__).parent
PROBES = {"getattr", "hasattr"}


def _mentions_any(hint: object) -> bool:
    if hint is typing.Any:
        return True
    return any(_mentions_any(arg) for arg in typing.get_args(hint))


def test_no_module_of_the_shape_package_probes_what_it_is_given() -> None:
    found = []
    for path in sorted(SHAPE_DIR.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                    and node.func.id in PROBES):
                found.append(f"{path.name}:{node.lineno}: {node.func.id}(...)")
            if isinstance(node, ast.Name) and node.id == "runtime_checkable":
                found.append(f"{path.name}:{node.lineno}: runtime_checkable")
    assert not found, "run-time probes in cdmsense.shape:\n" + "\n".join(found)


def test_the_stream_s_ports_are_typed_without_any() -> None:
    names = {"ScanStatus": ScanStatus, "np": np}
    loose = []
    for proto in (JointEstimator, Prediction, ScanFeed):
        for name, member in inspect.getmembers(proto):
            if name.startswith("_"):
                continue
            target = member.fget if isinstance(member, property) else member
            if not callable(target):
                continue
            hints = typing.get_type_hints(target, localns=names)
            loose += [f"{proto.__name__}.{name}: {k}" for k, v in hints.items()
                      if _mentions_any(v)]
    assert not loose, f"typed Any: {loose}"


class DepthModel(PaperModel):
    """A model with the depth among its inputs: it answers between sections too."""

    any_depth = True

    def __init__(self) -> None:
        super().__init__()
        self.seqs: list[int] = []

    def note_seq(self, seq: int) -> None:
        self.seqs.append(seq)

    def predict(self, rl: float, rr: float, el_mm: float, er_mm: float,
                section: int) -> FakePrediction:
        self.calls.append((rl, rr, el_mm, er_mm, section))
        return FakePrediction({section: (1.0, 2.0)}, 1.0, {section: 0.5, 7: 1.0})


async def test_the_stream_asks_a_depth_model_between_sections_and_tells_it_every_seq() -> None:
    rig = FakeRig()
    model = DepthModel()
    stream = ShapeStream(rig, mm_per_count=MM_PER_COUNT,
                         section_depths_mm=DEFAULT_SECTION_DEPTHS_MM, estimator=model)
    midway = round((DEFAULT_SECTION_DEPTHS_MM[0] + DEFAULT_SECTION_DEPTHS_MM[1]) / 2
                   / MM_PER_COUNT)
    between = Sample(seq=2, t_ms=100, rl=500.0, rr=510.0, el=midway, er=midway, ma=0, mb=0)
    got = []
    with stream.subscribe(maxsize=4) as frames:
        task = asyncio.create_task(stream.run())
        try:
            await asyncio.sleep(0)
            for s in (sample(1, section=1), between):
                rig.samples.publish(s)
                got.append(await asyncio.wait_for(frames.get(), 10.0))
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
    assert model.seqs == [1, 2] and len(model.calls) == 2
    assert got[1].wire["at_section"] is False
    # Joint 7 is no joint: only the radii of joints 1..5 reach the frame.
    joints = got[1].wire["joints"]
    assert joints and all(1 <= j["n"] <= 5 and j.get("r90_mm") == 0.5 for j in joints)


def test_the_scan_mode_hears_the_latch_as_its_typed_event() -> None:
    hints = typing.get_type_hints(ScanMode.run, localns={"LatchEvent": LatchEvent})
    assert not _mentions_any(hints["subscribe_estop"])
    assert "object" not in str(hints["subscribe_estop"])
