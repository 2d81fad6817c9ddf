"""The topics CDMSense writes to MCAP and serves to Foxglove, with their JSON Schemas.

A recording and the live Foxglove server carry the same topic names, so one layout opens on
either. Everything is JSON (schema encoding ``jsonschema``): the files open in Foxglove or
Lichtblick without ROS and without protobuf. The ``foxglove.*`` schema names tell the viewer
to draw a topic as a scene, a transform tree or an image; their JSON follows the Foxglove
schemas' field names, with bytes as base64 and times as ``{"sec", "nsec"}``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

SAMPLE = "/rig/sample"
SIGNALS = "/signals"
ESTIMATE = "/estimate"
SHAPE = "/shape"
TF = "/tf"
IMAGE = "/camera/image"
EVENTS = "/events"
TRIAL_ROW = "/trial/row"

PROFILE = ""  # not a ROS profile: plain JSON channels
METADATA_NAME = "cdmsense"
# One more metadata record per trial in a file that is not the trial's own (the whole run's):
# {"trial": <the trial's JSON, as in the trial file's "trial" key>}, so its replay knows the spec.
TRIAL_METADATA_NAME = "cdmsense.trial"

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_STR = {"type": "string"}
_TIME = {"type": "object", "title": "time",
         "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
_QUAT = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM}}
_COLOR = {"type": "object", "properties": {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}


def _obj(props: dict[str, Any], title: str = "", required: list[str] | None = None
         ) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        out["title"] = title
    if required:
        out["required"] = required
    return out


def _arr(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


SAMPLE_SCHEMA = _obj({
    "seq": _INT, "t_ms": _INT, "rl": _NUM, "rr": _NUM, "el": _INT, "er": _INT,
    "ma": _INT, "mb": _INT, "flags": _INT,
}, "cdmsense.RigSample: one decoded serial sample (ADC values, encoder counts, steps)",
    ["seq", "t_ms", "rl", "rr", "el", "er", "ma", "mb", "flags"])

SIGNALS_SCHEMA = _obj({
    "t_ms": _INT, "R_L": _NUM, "R_R": _NUM,
    "E_L": {**_NUM, "description": "left rack insertion, mm"},
    "E_R": {**_NUM, "description": "right rack insertion, mm"},
    "A": {**_INT, "description": "actuator A, steps"},
    "B": {**_INT, "description": "actuator B, steps"},
}, "cdmsense.Signals: the network's inputs and the actuators, ready to plot")

_JOINT = _obj({"n": _INT, "x": _NUM, "y": _NUM, "age_ms": _NUM,
               "source": {**_STR, "description": "model (the network) or scan (the scan fusion)"},
               "stale": {"type": "boolean"},
               "s_mm": {**_NUM, "description": "arc length of the estimated point, mm"},
               "sigma_mm": _NUM, "r90_mm": {**_NUM, "description": "90 % radius, mm"}})
_SCAN = _obj({"state": _STR, "sweeps": _INT,
              "depth_mm": {"type": ["number", "null"], "description": "racks' depth, mm"}})
ESTIMATE_SCHEMA = _obj({
    "type": _STR, "seq": _INT, "t": _NUM, "joints": _arr(_JOINT),
    "curve": _arr(_arr(_NUM)), "tip_deg": _NUM,
    "truth": {"type": ["array", "null"], "items": _arr(_NUM)},
    "latency_us": _obj({"infer": _NUM, "total": _NUM}), "section": _INT,
    "model": {"type": "boolean"}, "model_state": _STR, "at_section": {"type": "boolean"},
    "stale_after_ms": _NUM, "camera": _STR,
    "sample": _obj({"t_ms": _INT, "rl": _NUM, "rr": _NUM, "el_mm": _NUM, "er_mm": _NUM,
                    "ma": _INT, "mb": _INT, "flags": _INT}),
    "scan": {**_SCAN, "description": "present while the scan mode runs"},
}, "cdmsense.Estimate: one /ws/shape frame (DESIGN §6), joints in mm, with uncertainty "
   "fields when the estimator gives them")

EVENT_SCHEMA = _obj({"topic": _STR}, "cdmsense.Event: a trial, campaign or rig event")

TRIAL_ROW_SCHEMA = _obj({
    "trial_id": _INT, "index": _INT,
    "sample_seqs": {"type": ["array", "null"], "items": _INT,
                    "description": "seq of the first and last serial sample averaged"},
    "row": {"type": "object"},
}, "cdmsense.TrialRow: a committed trial row and the samples it averaged")

_LINE = _obj({"type": _INT, "pose": _POSE, "thickness": _NUM,
              "scale_invariant": {"type": "boolean"}, "points": _arr(_VEC3), "color": _COLOR,
              "colors": _arr(_COLOR), "indices": _arr(_INT)})
_SPHERE = _obj({"pose": _POSE, "size": _VEC3, "color": _COLOR})
_ENTITY = _obj({
    "timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _TIME,
    "frame_locked": {"type": "boolean"}, "metadata": _arr(_obj({"key": _STR, "value": _STR})),
    "arrows": _arr({}), "cubes": _arr({}), "spheres": _arr(_SPHERE), "cylinders": _arr({}),
    "lines": _arr(_LINE), "triangles": _arr({}), "texts": _arr({}), "models": _arr({}),
})
SCENE_UPDATE_SCHEMA = _obj({"deletions": _arr({}), "entities": _arr(_ENTITY)},
                           "foxglove.SceneUpdate")
_TRANSFORM = _obj({"timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
                   "translation": _VEC3, "rotation": _QUAT})
FRAME_TRANSFORMS_SCHEMA = _obj({"transforms": _arr(_TRANSFORM)}, "foxglove.FrameTransforms")
COMPRESSED_IMAGE_SCHEMA = _obj({
    "timestamp": _TIME, "frame_id": _STR,
    "data": {"type": "string", "contentEncoding": "base64"}, "format": _STR,
}, "foxglove.CompressedImage")


@dataclass(frozen=True, slots=True)
class Topic:
    name: str
    schema_name: str
    schema: dict[str, Any]

    @property
    def schema_bytes(self) -> bytes:
        return json.dumps(self.schema, separators=(",", ":")).encode()


TOPICS: dict[str, Topic] = {t.name: t for t in (
    Topic(SAMPLE, "cdmsense.RigSample", SAMPLE_SCHEMA),
    Topic(SIGNALS, "cdmsense.Signals", SIGNALS_SCHEMA),
    Topic(ESTIMATE, "cdmsense.Estimate", ESTIMATE_SCHEMA),
    Topic(SHAPE, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    Topic(TF, "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA),
    Topic(IMAGE, "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA),
    Topic(EVENTS, "cdmsense.Event", EVENT_SCHEMA),
    Topic(TRIAL_ROW, "cdmsense.TrialRow", TRIAL_ROW_SCHEMA),
)}
