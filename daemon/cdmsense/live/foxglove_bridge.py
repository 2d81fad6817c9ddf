"""``--foxglove-port PORT``: the live shape, transforms, camera, signals and events in Foxglove.

The Foxglove SDK's own WebSocket server (``foxglove.websocket.v1``) on loopback: the shape
as ``/shape`` (``foxglove.SceneUpdate``: the estimate's curve and the camera's joints in
another colour), the ``/tf`` tree ``cdm_base → joint1 … joint5 → tip``, ``/camera/image``
(``foxglove.CompressedImage``), ``/signals`` (JSON: R_L, R_R, E_L, E_R, A, B) and
``/events`` (JSON). The topics and pictures are the recordings' (:mod:`cdmsense.recording`),
so one layout serves both.

The loop only hands references to a thread through a bounded queue (a full queue drops the
oldest frame); building and sending messages happens there. The server has no access-token
check: it binds loopback unless ``--foxglove-allow-remote`` says otherwise.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

import cv2

from cdmsense.bus import Hub
from cdmsense.config import is_loopback
from cdmsense.recording import scene
from cdmsense.recording import topics as tp
from cdmsense.recording.encode import dumps
from cdmsense.recording.handoff import HandOff
from cdmsense.recording.recorder import FrameTap, ShapeSinks
from cdmsense.shape.frame import ShapeFrame

log = logging.getLogger(__name__)


class FoxgloveConfigError(ValueError):
    """The Foxglove options ask for something refused (a public bind without the flag)."""


def check_bind(host: str, allow_remote: bool) -> None:
    if not is_loopback(host) and not allow_remote:
        raise FoxgloveConfigError(
            f"--foxglove-host {host} is not a loopback address; the Foxglove server has no "
            "token check, so a non-loopback bind needs --foxglove-allow-remote")


class _Stop:
    pass


class FoxgloveBridge:
    """Run :meth:`run` under the supervisor; ``port`` is the bound port once started."""

    def __init__(self, shape: ShapeSinks, hub: Hub, *, host: str = "127.0.0.1", port: int = 8765,
                 allow_remote: bool = False, camera: FrameTap | None = None,
                 camera_fps: float = 10.0, scene_hz: float = 30.0, jpeg_quality: int = 80,
                 queue_size: int = 256) -> None:
        check_bind(host, allow_remote)
        try:
            import foxglove  # noqa: F401
        except ImportError:
            raise FoxgloveConfigError(
                "--foxglove-port needs the foxglove extra: pip install 'cdmsense[foxglove]'"
            ) from None
        self.shape = shape
        self.hub = hub
        self.host = host
        self.requested_port = port
        self.camera = camera
        self.camera_fps = camera_fps
        self.scene_period_ns = 0 if scene_hz <= 0 else int(1e9 / scene_hz)
        self.jpeg_quality = jpeg_quality
        self.port: int | None = None
        self.sent = 0
        self._queue: HandOff[tuple[str, int, Any] | _Stop] = HandOff(
            queue_size, poll_s=0.002, drop_oldest=True)
        self._last_scene_ns = 0
        self._channels: dict[str, Any] = {}

    # --- lifetime -----------------------------------------------------------------------------

    async def run(self) -> None:
        import foxglove

        context = foxglove.Context()
        server = await asyncio.to_thread(foxglove.start_server, name="CDMSense", host=self.host,
                                         port=self.requested_port, context=context)
        self.port = server.port
        self._make_channels(context)
        if is_loopback(self.host):
            log.info("Foxglove server on ws://%s:%d (open it in Foxglove or Lichtblick)",
                     self.host, self.port)
        else:
            log.warning("Foxglove server on ws://%s:%d, NOT loopback: it has no token check; "
                        "anyone who reaches this address sees the live data", self.host,
                        self.port)
        thread = threading.Thread(target=self._send_loop, name="foxglove-bridge", daemon=True)
        thread.start()
        remove_sink = self.shape.add_sink(self._on_frame)
        try:
            async with asyncio.TaskGroup() as tasks:
                tasks.create_task(self._events(), name="foxglove-events")
                if self.camera is not None and self.camera_fps > 0:
                    tasks.create_task(self._images(self.camera), name="foxglove-camera")
        finally:
            remove_sink()
            await asyncio.shield(asyncio.to_thread(self._close, thread, server))

    def _close(self, thread: threading.Thread, server: Any) -> None:
        self._queue.put_always(_Stop())
        thread.join(5.0)
        server.stop()

    def status(self) -> dict[str, Any]:
        return {"host": self.host, "port": self.port, "sent": self.sent,
                "dropped": self._queue.dropped}

    # --- the loop side ------------------------------------------------------------------------

    def _put(self, item: tuple[str, int, Any]) -> None:
        self._queue.put(item)  # a full hand-off drops its oldest item: the newest wins

    def _on_frame(self, frame: ShapeFrame) -> None:
        self._put(("frame", time.time_ns(), frame.wire))

    async def _events(self) -> None:
        with self.hub.subscribe(maxsize=256) as events:
            async for event in events:
                self._put(("event", time.time_ns(), event))

    async def _images(self, camera: FrameTap) -> None:
        last = -1
        while True:
            await asyncio.sleep(1.0 / self.camera_fps)
            newest = camera.latest_raw()
            if newest is not None and newest[0] != last:
                last = newest[0]
                self._put(("image", time.time_ns(), newest[1]))

    # --- the thread ---------------------------------------------------------------------------

    def _make_channels(self, context: Any) -> None:
        from foxglove import Channel, Schema
        from foxglove.channels import (
            CompressedImageChannel,
            FrameTransformsChannel,
            SceneUpdateChannel,
        )

        self._channels = {
            tp.SHAPE: SceneUpdateChannel(tp.SHAPE, context=context),
            tp.TF: FrameTransformsChannel(tp.TF, context=context),
            tp.IMAGE: CompressedImageChannel(tp.IMAGE, context=context),
        }
        for topic in (tp.SIGNALS, tp.EVENTS, tp.ESTIMATE):
            t = tp.TOPICS[topic]
            schema = Schema(name=t.schema_name, encoding="jsonschema", data=t.schema_bytes)
            self._channels[topic] = Channel(topic, schema=schema, message_encoding="json",
                                            context=context)

    def _send_loop(self) -> None:
        while True:
            item = self._queue.get(1.0)
            if item is None:
                continue
            if isinstance(item, _Stop):
                return
            kind, t_ns, payload = item
            try:
                self._send(kind, t_ns, payload)
                self.sent += 1
            except Exception:
                log.exception("Foxglove bridge: could not send a %s", kind)

    def _send(self, kind: str, t_ns: int, payload: Any) -> None:
        if kind == "frame":
            wire: Mapping[str, Any] = payload
            sample = wire.get("sample")
            if sample is not None:
                self._channels[tp.SIGNALS].log(dumps({
                    "t_ms": sample["t_ms"], "R_L": sample["rl"], "R_R": sample["rr"],
                    "E_L": sample["el_mm"], "E_R": sample["er_mm"], "A": sample["ma"],
                    "B": sample["mb"]}), log_time=t_ns)
            self._channels[tp.ESTIMATE].log(dumps(wire), log_time=t_ns)
            if t_ns - self._last_scene_ns >= self.scene_period_ns:
                self._last_scene_ns = t_ns
                self._channels[tp.SHAPE].log(sdk_scene(scene.scene_update(wire, t_ns)),
                                             log_time=t_ns)
                self._channels[tp.TF].log(sdk_transforms(scene.frame_transforms(wire, t_ns)),
                                          log_time=t_ns)
        elif kind == "event":
            self._channels[tp.EVENTS].log(json.dumps(payload, default=str).encode(),
                                          log_time=t_ns)
        elif kind == "image":
            from foxglove.messages import CompressedImage

            ok, jpeg = cv2.imencode(".jpg", payload, [cv2.IMWRITE_JPEG_QUALITY,
                                                      self.jpeg_quality])
            if ok:
                self._channels[tp.IMAGE].log(CompressedImage(
                    timestamp=_ts(scene.stamp(t_ns)), frame_id="camera", data=jpeg.tobytes(),
                    format="jpeg"), log_time=t_ns)


# --- the recordings' JSON as the SDK's messages ---------------------------------------------

def _ts(d: Mapping[str, int]) -> Any:
    from foxglove.messages import Timestamp

    return Timestamp(d["sec"], d["nsec"])


def _vec(d: Mapping[str, float]) -> Any:
    from foxglove.messages import Vector3

    return Vector3(x=d["x"], y=d["y"], z=d["z"])


def _pose(d: Mapping[str, Any]) -> Any:
    from foxglove.messages import Pose, Quaternion

    q = d["orientation"]
    return Pose(position=_vec(d["position"]),
                orientation=Quaternion(x=q["x"], y=q["y"], z=q["z"], w=q["w"]))


def _color(d: Mapping[str, float]) -> Any:
    from foxglove.messages import Color

    return Color(r=d["r"], g=d["g"], b=d["b"], a=d["a"])


def sdk_scene(d: Mapping[str, Any]) -> Any:
    from foxglove.messages import (
        Duration,
        LinePrimitive,
        LinePrimitiveLineType,
        Point3,
        SceneEntity,
        SceneEntityDeletion,
        SceneEntityDeletionType,
        SceneUpdate,
        SpherePrimitive,
    )

    entities = []
    for e in d["entities"]:
        entities.append(SceneEntity(
            timestamp=_ts(e["timestamp"]), frame_id=e["frame_id"], id=e["id"],
            lifetime=Duration(0, 0), frame_locked=e["frame_locked"],
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose(line["pose"]),
                                 thickness=line["thickness"],
                                 scale_invariant=line["scale_invariant"],
                                 points=[Point3(x=p["x"], y=p["y"], z=p["z"])
                                         for p in line["points"]],
                                 color=_color(line["color"])) for line in e["lines"]],
            spheres=[SpherePrimitive(pose=_pose(s["pose"]), size=_vec(s["size"]),
                                     color=_color(s["color"])) for s in e["spheres"]]))
    deletions = [SceneEntityDeletion(timestamp=_ts(x["timestamp"]),
                                     type=SceneEntityDeletionType.MatchingId, id=x["id"])
                 for x in d["deletions"]]
    return SceneUpdate(deletions=deletions, entities=entities)


def sdk_transforms(d: Mapping[str, Any]) -> Any:
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion

    return FrameTransforms(transforms=[FrameTransform(
        timestamp=_ts(t["timestamp"]), parent_frame_id=t["parent_frame_id"],
        child_frame_id=t["child_frame_id"], translation=_vec(t["translation"]),
        rotation=Quaternion(**t["rotation"])) for t in d["transforms"]])
