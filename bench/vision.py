"""Benchmark of the per-frame camera pipeline at 1920x1080, on one thread, with accuracy figures.

Renders C-shaped CDM frames with the twin's camera (known truth), then times the whole per-frame
pipeline (HSV segmentation, clean-up, sub-pixel centroids, joint labelling, tool-frame transform)
for three ways of finding the blobs, in the same run:

- ``roi contours``: the shipped detector: coarse masks on a 4x smaller frame, then contours and
  moments in small full-resolution regions;
- ``full-frame contours``: the same contours and moments on full-resolution masks;
- ``connected components``: full-resolution masks and ``cv2.connectedComponentsWithStats``
  (centroids are the means of the mask's pixels), the usual baseline.

Run: ``.venv/bin/python bench/vision.py`` (``--help`` for the options).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from cdmsense.sim.camera_render import (
    CameraRenderer,
    CameraScene,
    RenderedFrame,
    synthetic_c_shape,
)
from cdmsense.vision.config import MarkerDetectionConfig
from cdmsense.vision.markers import Blob, MarkerDetection, MarkerDetector, hsv_mask
from cdmsense.vision.pipeline import MarkerPipeline
from cdmsense.vision.tool_frame import CameraModel

Image = NDArray[np.uint8]


def connected_components_detection(image: Image, config: MarkerDetectionConfig) -> MarkerDetection:
    """The baseline: full-frame masks, opening, connected components, area filter."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    k = config.open_kernel_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)) if k > 1 else None
    found = []
    height, width = image.shape[:2]
    for colour in (config.red, config.blue):
        mask = hsv_mask(hsv, colour)
        if kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        blobs = []
        for i in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[i])
            if not config.min_area_px <= area <= config.max_area_px:
                continue
            touches = x == 0 or y == 0 or x + w >= width or y + h >= height
            blobs.append(Blob(float(centroids[i][0]), float(centroids[i][1]), area, touches))
        found.append(tuple(blobs))
    return MarkerDetection(red=found[0], blue=found[1])


@dataclass(frozen=True, slots=True)
class Result:
    name: str
    times_ms: NDArray[np.float64]
    cpu_ms: NDArray[np.float64]
    centroid_errors_px: NDArray[np.float64]
    joint_errors_mm: NDArray[np.float64]
    flagged: int

    def row(self) -> dict[str, float | int | str]:
        t = self.times_ms
        return {
            "method": self.name,
            "fps": float(1000.0 / t.mean()),
            "p50_ms": float(np.percentile(t, 50)),
            "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(t.max()),
            "cpu_p50_ms": float(np.percentile(self.cpu_ms, 50)),
            "cpu_p99_ms": float(np.percentile(self.cpu_ms, 99)),
            "centroid_mean_px": float(self.centroid_errors_px.mean()),
            "centroid_p99_px": float(np.percentile(self.centroid_errors_px, 99)),
            "joint_mean_mm": float(self.joint_errors_mm.mean()),
            "joint_p99_mm": float(np.percentile(self.joint_errors_mm, 99)),
            "joint_max_mm": float(self.joint_errors_mm.max()),
            "flagged": self.flagged,
        }


def measure(
    name: str,
    detect: Callable[[Image], MarkerDetection],
    pipeline: MarkerPipeline,
    frames: list[tuple[CameraScene, RenderedFrame]],
    repeat: int,
) -> Result:
    for _, frame in frames[:3]:  # warm-up: caches, page faults
        pipeline.observe(detect(frame.image), 0.0)
    times, cpu = [], []
    for _ in range(repeat):
        for _, frame in frames:
            started, started_cpu = time.perf_counter(), time.thread_time()
            pipeline.observe(detect(frame.image), 0.0, started=started)
            cpu.append((time.thread_time() - started_cpu) * 1e3)
            times.append((time.perf_counter() - started) * 1e3)
    centroid_errors, joint_errors, flagged = [], [], 0
    for scene, frame in frames:
        detection = detect(frame.image)
        for blobs, truth in (
            (detection.red, frame.joints_px),
            (detection.blue, frame.base_markers_px),
        ):
            points = MarkerDetection.points(blobs)
            if len(points):
                distances = np.linalg.norm(points[:, None] - truth[None], axis=2)
                centroid_errors.extend(distances.min(axis=0))
        observation = pipeline.observe(detection, 0.0)
        if observation.joints_mm is None:
            flagged += 1
        else:
            joint_errors.extend(np.linalg.norm(observation.joints_mm - scene.joints_mm, axis=1))
    return Result(
        name,
        np.asarray(times),
        np.asarray(cpu),
        np.asarray(centroid_errors),
        np.asarray(joint_errors) if joint_errors else np.full(1, np.nan),
        flagged,
    )


def save_snapshot(path: str, renderer: CameraRenderer, pipeline: MarkerPipeline) -> None:
    frame = renderer.render(synthetic_c_shape(60.0))
    observation = pipeline.analyze(frame.image, timestamp_s=0.0, frame_seq=1)
    annotated = pipeline.annotate(frame.image, observation)
    small = cv2.resize(annotated, (1280, 720), interpolation=cv2.INTER_AREA)
    if not cv2.imwrite(path, small, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"cannot write {path}")
    print(f"annotated twin frame saved to {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=19, help="rendered frames (tip -90..+90°)")
    parser.add_argument("--repeat", type=int, default=10, help="timed passes over the frames")
    parser.add_argument("--seed", type=int, default=0, help="renderer seed")
    parser.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads (default 1)")
    parser.add_argument(
        "--centroid",
        choices=("weighted", "contour"),
        default="weighted",
        help="centroid of the shipped detector (default: weighted)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    parser.add_argument(
        "--snapshot",
        metavar="PNG",
        help="also save an annotated twin frame (tip +60°, 1280x720) to this file",
    )
    args = parser.parse_args(argv)

    cv2.setNumThreads(args.threads)
    renderer = CameraRenderer(seed=args.seed)
    lens = renderer.lens
    camera = CameraModel(lens.camera_matrix, lens.dist_coeffs, renderer.px_per_mm)
    frames = []
    for tip_deg in np.linspace(-90.0, 90.0, args.frames):
        scene = synthetic_c_shape(float(tip_deg))
        frames.append((scene, renderer.render(scene)))

    config = MarkerDetectionConfig(centroid=args.centroid)
    pipeline = MarkerPipeline(camera, config)
    contour = MarkerDetector(config.model_copy(update={"centroid": "contour"}))
    methods: list[tuple[str, Callable[[Image], MarkerDetection]]] = [
        (f"roi contours ({args.centroid})", pipeline.detector.detect),
        ("roi contours (contour)", contour.detect),
        (f"full-frame contours ({args.centroid})", pipeline.detector.detect_full_frame),
        ("connected components", lambda image: connected_components_detection(image, config)),
    ]
    if args.snapshot:
        save_snapshot(args.snapshot, renderer, pipeline)
    results = [measure(name, fn, pipeline, frames, args.repeat) for name, fn in methods]
    rows = [r.row() for r in results]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    n = len(results[0].times_ms)
    print(
        f"vision pipeline, {lens.image_size[0]}x{lens.image_size[1]}, cv2 threads={args.threads},"
        f" {len(frames)} frames x {args.repeat} passes = {n} timed frames, OpenCV {cv2.__version__}"
    )
    print(
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (wall-clock times include"
        " other processes' preemption; cpu = this thread's CPU time per frame)"
    )
    header = (
        f"{'method':34} {'fps':>6} {'wall ms':>15} {'cpu ms':>15}"
        f" {'centroid px':>15} {'joint mm':>22} {'flag':>4}"
    )
    sub = f"{'':34} {'':>6}" + "".join(
        f" {c:>7}" for c in ("p50", "p99", "p50", "p99", "mean", "p99", "mean", "p99", "max")
    )
    print(header)
    print(sub)
    print("-" * len(sub + "     "))
    for row in rows:
        print(
            f"{row['method']:34} {row['fps']:6.1f} {row['p50_ms']:7.2f} {row['p99_ms']:7.2f}"
            f" {row['cpu_p50_ms']:7.2f} {row['cpu_p99_ms']:7.2f}"
            f" {row['centroid_mean_px']:7.4f} {row['centroid_p99_px']:7.4f}"
            f" {row['joint_mean_mm']:7.4f} {row['joint_p99_mm']:7.4f} {row['joint_max_mm']:7.4f}"
            f" {row['flagged']:4d}"
        )
    shipped, baseline = rows[0], rows[-1]
    print(
        f"\nshipped detector: {baseline['p50_ms'] / shipped['p50_ms']:.1f}x faster than connected"
        f" components at p50 (wall), {baseline['cpu_p50_ms'] / shipped['cpu_p50_ms']:.1f}x in CPU"
        f" time; target p99 <= 10 ms: wall {shipped['p99_ms']:.2f} ms"
        f" ({'met' if shipped['p99_ms'] <= 10 else 'MISSED'}),"
        f" cpu {shipped['cpu_p99_ms']:.2f} ms"
        f" ({'met' if shipped['cpu_p99_ms'] <= 10 else 'MISSED'})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
