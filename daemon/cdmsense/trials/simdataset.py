"""``cdmsense sim-dataset``: a whole campaign on the digital twin, faster than real time.

The twin runs in-process behind the in-process port on a sped-up ``MonotonicClock``; the data
goes through the same :class:`~cdmsense.rig.link.RigLink`, :class:`TrialManager` and store as on
the rig, and comes out as the same archive (plus the extracted CSVs and manifest).

Ground truth, by ``ground_truth``:

- ``world`` (default): the twin world's joint positions, read the way a camera samples them (one
  reading per frame period of the twin clock) with the camera's measured noise added. Fast.
- ``camera``: rendered 1080p frames through the real vision pipeline and camera task. Faithful,
  and limited by rendering and segmentation (tens of ms a frame), not by the twin.
- ``none``: rows without ground truth (marked ``no_camera``).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import shutil
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cdmsense.camera.averaging import JointsAverage
from cdmsense.clock import Clock, MonotonicClock
from cdmsense.estop import EStopLatched
from cdmsense.rig.link import LinkTiming, RigLink
from cdmsense.rig.port import PortClosed
from cdmsense.sim.camera_truth import CameraTruthModel
from cdmsense.sim.inprocess import InProcessTwin, running_inprocess_twin
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import TwinWorld
from cdmsense.store.db import Store
from cdmsense.store.records import CampaignRecord
from cdmsense.trials.archive import extract_archive
from cdmsense.trials.manager import TrialManager
from cdmsense.trials.ports import GroundTruthSource
from cdmsense.trials.runner import RunnerConfig
from cdmsense.trials.spec import CampaignSpec

log = logging.getLogger(__name__)

GroundTruthMode = Literal["world", "camera", "none"]

# 0.13 px reprojection error at 10.37 px/mm (the paper's calibration), per frame and axis.
CAMERA_NOISE_MM = 0.13 / 10.37


class TwinJointTruth:
    """Ground truth from the twin's world as the camera measures it, one frame per period.

    Each frame is the world's joints through :class:`CameraTruthModel`: the camera's
    systematic errors (lens residual, lighting bias) and its per-frame noise (marker centroids
    and the tool frame from the noisy base pair), as ``params`` set them.
    """

    def __init__(self, world: TwinWorld, clock: Clock, *, fps: float = 15.0,
                 noise_mm: float = CAMERA_NOISE_MM, seed: int = 0,
                 params: TwinParams | None = None) -> None:
        self.world = world
        self.clock = clock
        self.period_s = 1.0 / fps
        self.noise_mm = noise_mm
        base = params if params is not None else world.params
        self.model = CameraTruthModel(dataclasses.replace(base, camera_noise_mm=noise_mm),
                                      world.units.camera, seed)

    async def collect(self, n_frames: int, timeout_s: float) -> JointsAverage:
        frames = []
        t_first: float | None = None
        for _ in range(n_frames):
            await self.clock.sleep(self.period_s)
            t_first = self.clock.now() if t_first is None else t_first
            frames.append(self.model.frames(self.world.joint_positions_mm(),
                                            self.world.joint_angles_deg(), 1)[0])
        stack = np.stack(frames)
        return JointsAverage(joints_mm=stack.mean(axis=0), std_mm=stack.std(axis=0),
                             count=n_frames, requested=n_frames, flagged=0, flag_reasons=(),
                             first_timestamp_s=t_first, last_timestamp_s=self.clock.now())


@contextlib.asynccontextmanager
async def _rendered_camera(twin: InProcessTwin, seed: int
                           ) -> AsyncIterator[tuple[GroundTruthSource, dict[str, Any]]]:
    from cdmsense.camera.task import CameraTask
    from cdmsense.camera.twin_source import TwinCameraSource
    from cdmsense.sim.camera_render import CameraRenderer, scene_from_shape
    from cdmsense.vision.pipeline import MarkerPipeline
    from cdmsense.vision.tool_frame import CameraModel

    renderer = CameraRenderer(seed=seed)
    lens = renderer.lens
    model = CameraModel(lens.camera_matrix, lens.dist_coeffs, renderer.px_per_mm)
    world = twin.world
    task = CameraTask(TwinCameraSource(lambda: scene_from_shape(world), renderer, fps=None),
                      MarkerPipeline(model))
    runner = asyncio.create_task(task.run(), name="sim-dataset-camera")
    calibration = {"source": "twin renderer lens (exact intrinsics)",
                   "camera_matrix": np.asarray(lens.camera_matrix).tolist(),
                   "dist_coeffs": np.asarray(lens.dist_coeffs).ravel().tolist(),
                   "px_per_mm": renderer.px_per_mm}
    try:
        yield task, calibration
    finally:
        runner.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner


async def sim_dataset(
    out: Path,
    seed: int,
    spec: CampaignSpec,
    *,
    time_scale: float = 100.0,
    ground_truth: GroundTruthMode = "world",
    params: TwinParams | None = None,
    on_progress: Callable[[dict[str, Any]], None] | None = None,
    timeout_s: float | None = None,
) -> Path:
    """Run ``spec`` on a twin seeded with ``seed``; write the archive and its CSVs into ``out``.

    ``params`` replaces the twin's parameters (default: the realistic profile seeded ``seed``;
    e.g. ``TwinParams.clean(seed)``; its camera fields set the world truth's errors); give it a
    ``watchdog_s`` that suits the time scale. Returns the archive's path
    (``out/cdmsense-dataset-seed<N>.zip``); ``out/paper``,
    ``out/full`` and ``out/manifest.json`` hold its extracted content. Raises ``RuntimeError``
    if the campaign does not complete.
    """
    # The firmware watchdog counts twin time; sped up, 2 s would be a few ms of real time, less
    # than an event-loop hiccup. Unless told otherwise it is stretched to 0.2 s of real time.
    twin_params = params if params is not None else TwinParams.realistic(
        seed, watchdog_s=max(2.0, 0.2 * time_scale))
    await asyncio.to_thread(out.mkdir, parents=True, exist_ok=True)
    clock = MonotonicClock(time_scale)
    # The firmware watchdog (2 s of twin time) must hear from the host in twin time.
    timing = LinkTiming(ping_interval_s=min(0.5, 0.5 / time_scale), backoff_initial_s=0.02,
                        backoff_max_s=0.2, hello_retry_s=0.1)
    work = Path(tempfile.mkdtemp(prefix="cdmsense-sim-dataset-"))
    t0 = time.perf_counter()
    try:
        async with running_inprocess_twin(twin_params, clock, closed_error=PortClosed) as twin:
            link = RigLink(twin.opener, timing)
            link_task = asyncio.create_task(link.run(), name="sim-dataset-rig-link")
            store = Store.open(work)
            try:
                async with contextlib.AsyncExitStack() as stack:
                    camera: GroundTruthSource | None = None
                    calibration: dict[str, Any] | None = None
                    if ground_truth == "world":
                        camera = TwinJointTruth(twin.world, clock, seed=seed,
                                                noise_mm=twin_params.camera_noise_mm,
                                                params=twin_params)
                        calibration = {"source": "twin world joints through the camera's "
                                                 "error model (sim/camera_truth.py)",
                                       "noise_mm_per_frame": twin_params.camera_noise_mm}
                    elif ground_truth == "camera":
                        camera, calibration = await stack.enter_async_context(
                            _rendered_camera(twin, seed))
                    identity: dict[str, Any] = {
                        "rig": {"kind": "digital twin", "transport": "in-process",
                                "time_scale": time_scale, "seed": seed},
                        "twin": {"params": _jsonable(dataclasses.asdict(twin_params)),
                                 "units": twin.world.units.describe()},
                        "ground_truth": ground_truth,
                    }
                    if calibration is not None:
                        identity["calibration"] = calibration
                    config = RunnerConfig(mm_per_count=twin_params.mm_per_count,
                                          section_depths_mm=tuple(
                                              twin_params.section_depth_counts(k)
                                              * twin_params.mm_per_count for k in range(1, 6)),
                                          link_backoff_s=0.02)
                    hub = _ProgressHub(on_progress)
                    manager = TrialManager(store, link, camera=camera, clock=clock,
                                           config=config, identity=lambda: identity, hub=hub)
                    await link.wait_connected(10.0)
                    await manager.start()
                    try:
                        try:
                            campaign = manager.submit_campaign(spec)
                        except EStopLatched as exc:  # the watchdog tripped before it began
                            raise RuntimeError(f"the campaign could not start: {exc}") from None
                        done = await _until_ended_or_held(manager, hub, campaign.id, timeout_s)
                        if done.state != "completed":
                            raise RuntimeError(
                                f"campaign {done.id} ended {done.state}: {done.reason}")
                        archive = await manager.archive(
                            campaign.id, out / f"cdmsense-dataset-seed{seed}.zip")
                    finally:
                        await manager.stop()
            finally:
                link_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await link_task
                store.close()
        await asyncio.to_thread(extract_archive, archive, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    log.info("sim-dataset: %s in %.1f s", archive, time.perf_counter() - t0)
    return archive


async def _until_ended_or_held(manager: TrialManager, hub: _ProgressHub, campaign_id: int,
                               timeout_s: float | None) -> CampaignRecord:
    """The campaign once it has ended; ``RuntimeError`` as soon as it is held instead.

    A held campaign (an e-stop, the firmware's watchdog on a host that stalled) waits for an
    operator's resume, and a headless run has none: waiting for its end would wait for ever.
    """
    ended = asyncio.create_task(manager.wait_campaign(campaign_id, timeout_s=timeout_s),
                                name="sim-dataset-campaign-end")
    held = asyncio.create_task(hub.held.wait(), name="sim-dataset-campaign-held")
    try:
        await asyncio.wait({ended, held}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in (ended, held):
            task.cancel()
        await asyncio.gather(ended, held, return_exceptions=True)
    if ended.done() and not ended.cancelled():
        return ended.result()  # raises what the wait raised (its timeout)
    engagement = manager.estop.engagement
    why = (f"by the e-stop ({engagement.describe()})" if engagement is not None
           else f"({hub.held_reason})")
    raise RuntimeError(f"campaign {campaign_id} was held {why}, and sim-dataset has no operator "
                       "to resume it; the rows so far are discarded. A firmware watchdog stop "
                       "means the host stalled for longer than the twin's watchdog: a busy "
                       "machine, or a --time-scale too high for it")


class _ProgressHub:
    """Forwards campaign progress to a callback (the CLI's progress line), and notices when the
    campaign is held (:attr:`held`, :attr:`held_reason`)."""

    def __init__(self, on_progress: Callable[[dict[str, Any]], None] | None) -> None:
        self._on_progress = on_progress
        self.held = asyncio.Event()
        self.held_reason = ""

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        held = topic == "campaign.state" and payload.get("state") == "paused"
        if held and not self.held.is_set():
            self.held_reason = str(payload.get("reason", ""))
            self.held.set()
        if self._on_progress is not None and topic in ("campaign.progress", "campaign.state"):
            self._on_progress({"topic": topic, **payload})


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | int | str | bool) or value is None:
        return value
    return repr(value)
