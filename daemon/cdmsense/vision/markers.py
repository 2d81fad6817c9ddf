"""Red joint markers and the blue base pair: HSV segmentation and sub-pixel centroids.

Coarse to fine: the colour masks are first computed on a frame ``downscale`` times smaller, which
only says *where* to look; every centroid is then measured at full resolution inside a small
region around each coarse hit (HSV, threshold, morphological opening, external contours, moments).
At 1080p this is several times faster than thresholding the full frame and labelling connected
components, and gives the same blobs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from cdmsense.vision.config import HsvRange, MarkerDetectionConfig

FloatArray = NDArray[np.float64]
Mask = NDArray[np.uint8]


@dataclass(frozen=True, slots=True)
class Blob:
    """One colour blob at full resolution."""

    x_px: float
    y_px: float
    area_px: float
    touches_edge: bool  # cut by the image border: its centroid cannot be trusted


@dataclass(frozen=True, slots=True)
class MarkerDetection:
    red: tuple[Blob, ...]
    blue: tuple[Blob, ...]

    @staticmethod
    def points(blobs: tuple[Blob, ...]) -> FloatArray:
        return np.array([(b.x_px, b.y_px) for b in blobs], dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True, slots=True)
class _Box:
    x0: int
    y0: int
    x1: int
    y1: int


def hsv_mask(hsv: NDArray[np.uint8], colour: HsvRange) -> Mask:
    """Pixels inside the HSV box; a wrapping hue range is the union of its two halves."""
    lo_sv = (colour.saturation_min, colour.value_min)
    hi_sv = (colour.saturation_max, colour.value_max)
    if not colour.wraps:
        lower = np.array([colour.hue_min, *lo_sv], dtype=np.uint8)
        upper = np.array([colour.hue_max, *hi_sv], dtype=np.uint8)
        return np.asarray(cv2.inRange(hsv, lower, upper), dtype=np.uint8)
    high = cv2.inRange(
        hsv,
        np.array([colour.hue_min, *lo_sv], dtype=np.uint8),
        np.array([179, *hi_sv], dtype=np.uint8),
    )
    low = cv2.inRange(
        hsv,
        np.array([0, *lo_sv], dtype=np.uint8),
        np.array([colour.hue_max, *hi_sv], dtype=np.uint8),
    )
    return np.asarray(cv2.bitwise_or(high, low), dtype=np.uint8)


class MarkerDetector:
    """Finds the marker blobs of one frame; reusable and thread-compatible (no shared state)."""

    def __init__(self, config: MarkerDetectionConfig | None = None) -> None:
        self.config = config if config is not None else MarkerDetectionConfig()
        k = self.config.open_kernel_px
        self._open_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)) if k > 1 else None
        d = self.config.weight_dilate_px
        self._dilate_kernel = (
            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1)) if d > 0 else None
        )

    def detect(self, image: NDArray[np.uint8]) -> MarkerDetection:
        """Coarse search on a downscaled copy, centroids at full resolution."""
        factor = self.config.downscale
        if factor == 1:
            return self.detect_full_frame(image)
        height, width = image.shape[:2]
        # Bilinear decimation (~0.5 ms at 1080p, INTER_AREA costs ~3 ms): enough to locate blobs.
        size = (width // factor, height // factor)
        small = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_LINEAR), np.uint8)
        small_hsv = _hsv(small)
        found: list[tuple[Blob, ...]] = []
        for colour in (self.config.red, self.config.blue):
            boxes = self._coarse_boxes(hsv_mask(small_hsv, colour), factor, width, height)
            blobs: list[Blob] = []
            for box in boxes:
                blobs.extend(self._fine(image, box, colour))
            found.append(_unique(blobs))
        return MarkerDetection(red=found[0], blue=found[1])

    def detect_full_frame(self, image: NDArray[np.uint8]) -> MarkerDetection:
        """The same blobs from full-resolution masks of the whole frame (slower; for comparison)."""
        height, width = image.shape[:2]
        whole = _Box(0, 0, width, height)
        hsv = _hsv(image)
        size = (width, height)
        red = self._blobs(hsv, hsv_mask(hsv, self.config.red), whole, size, self.config.red)
        blue = self._blobs(hsv, hsv_mask(hsv, self.config.blue), whole, size, self.config.blue)
        return MarkerDetection(red=tuple(red), blue=tuple(blue))

    # ------------------------------------------------------------------ internals

    def _coarse_boxes(self, mask: Mask, factor: int, width: int, height: int) -> list[_Box]:
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        margin = self.config.roi_margin_px
        boxes = []
        for contour in contours:
            x, y, w, h = cv2.boundingRect(contour)
            boxes.append(
                _Box(
                    max(0, x * factor - margin),
                    max(0, y * factor - margin),
                    min(width, (x + w) * factor + margin),
                    min(height, (y + h) * factor + margin),
                )
            )
        return _merge_overlapping(boxes)

    def _fine(self, image: NDArray[np.uint8], box: _Box, colour: HsvRange) -> list[Blob]:
        height, width = image.shape[:2]
        for _ in range(3):
            hsv = _hsv(image[box.y0 : box.y1, box.x0 : box.x1])
            mask = hsv_mask(hsv, colour)
            grown = self._grow_if_cut(mask, box, width, height)
            if grown is None:
                break
            box = grown
        else:
            hsv = _hsv(image[box.y0 : box.y1, box.x0 : box.x1])
            mask = hsv_mask(hsv, colour)
        return self._blobs(hsv, mask, box, (width, height), colour)

    def _grow_if_cut(self, mask: Mask, box: _Box, width: int, height: int) -> _Box | None:
        """A bigger box when a blob reaches an inner edge of this one (the coarse box was short)."""
        cut_left = box.x0 > 0 and bool(mask[:, 0].any())
        cut_right = box.x1 < width and bool(mask[:, -1].any())
        cut_top = box.y0 > 0 and bool(mask[0, :].any())
        cut_bottom = box.y1 < height and bool(mask[-1, :].any())
        if not (cut_left or cut_right or cut_top or cut_bottom):
            return None
        grow = 2 * self.config.roi_margin_px
        return _Box(
            max(0, box.x0 - grow * cut_left),
            max(0, box.y0 - grow * cut_top),
            min(width, box.x1 + grow * cut_right),
            min(height, box.y1 + grow * cut_bottom),
        )

    def _blobs(
        self,
        hsv: NDArray[np.uint8],
        mask: Mask,
        box: _Box,
        size: tuple[int, int],
        colour: HsvRange,
    ) -> list[Blob]:
        cfg = self.config
        if self._open_kernel is not None:
            mask = np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._open_kernel), np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        blobs = []
        for contour in contours:
            area = float(cv2.contourArea(contour))
            if not cfg.min_area_px <= area <= cfg.max_area_px:
                continue
            perimeter = float(cv2.arcLength(contour, True))
            if 4.0 * math.pi * area / (perimeter * perimeter) < cfg.min_circularity:
                continue
            x, y = self._centroid(hsv, np.asarray(contour, dtype=np.int32), colour)
            bx, by, bw, bh = cv2.boundingRect(contour)
            touches = (
                box.x0 + bx == 0
                or box.y0 + by == 0
                or box.x0 + bx + bw >= size[0]
                or box.y0 + by + bh >= size[1]
            )
            blobs.append(Blob(x + box.x0, y + box.y0, area, touches))
        return blobs

    def _centroid(
        self, hsv: NDArray[np.uint8], contour: NDArray[np.int32], colour: HsvRange
    ) -> tuple[float, float]:
        if self.config.centroid == "contour":
            m = cv2.moments(contour)
            return m["m10"] / m["m00"], m["m01"] / m["m00"]
        # Saturation does not change with the light's brightness and is nearly linear in how much
        # of a pixel the marker covers, so weighting by it counts edge pixels by their coverage.
        # Only pixels of (about) the marker's hue count: the green background is saturated too.
        cfg = self.config
        pad = cfg.weight_dilate_px + 1
        bx, by, bw, bh = cv2.boundingRect(contour)
        x0, y0 = max(0, bx - pad), max(0, by - pad)
        x1, y1 = min(hsv.shape[1], bx + bw + pad), min(hsv.shape[0], by + bh + pad)
        region = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
        cv2.drawContours(region, [contour], -1, 255, thickness=-1, offset=(-x0, -y0))
        if self._dilate_kernel is not None:
            region = cv2.dilate(region, self._dilate_kernel)
        saturation = hsv[y0:y1, x0:x1, 1].astype(np.float32)
        lo, hi = cfg.weight_saturation_min, cfg.weight_saturation_max
        weight = np.clip((saturation - lo) * np.float32(1.0 / (hi - lo)), 0.0, 1.0)
        hue_ok = hsv_mask(hsv[y0:y1, x0:x1], _hue_only(colour, cfg.weight_hue_margin))
        weight[(region == 0) | (hue_ok == 0)] = 0.0
        m = cv2.moments(weight)
        if m["m00"] <= 0:
            m = cv2.moments(contour)
            return m["m10"] / m["m00"], m["m01"] / m["m00"]
        return m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0


def _hue_only(colour: HsvRange, margin: int) -> HsvRange:
    """The colour's hue range widened by ``margin``, any saturation and value."""
    return HsvRange(
        hue_min=(colour.hue_min - margin) % 180,
        hue_max=(colour.hue_max + margin) % 180,
        saturation_min=0,
        value_min=0,
    )


def _hsv(bgr: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV), dtype=np.uint8)


def _merge_overlapping(boxes: list[_Box]) -> list[_Box]:
    """Union boxes that overlap, so one blob is never measured twice."""
    merged = sorted(boxes, key=lambda b: (b.x0, b.y0))
    changed = True
    while changed:
        changed = False
        out: list[_Box] = []
        for box in merged:
            for i, other in enumerate(out):
                if (
                    box.x0 < other.x1
                    and other.x0 < box.x1
                    and box.y0 < other.y1
                    and other.y0 < box.y1
                ):
                    out[i] = _Box(
                        min(box.x0, other.x0),
                        min(box.y0, other.y0),
                        max(box.x1, other.x1),
                        max(box.y1, other.y1),
                    )
                    changed = True
                    break
            else:
                out.append(box)
        merged = out
    return merged


def _unique(blobs: list[Blob], min_separation_px: float = 2.0) -> tuple[Blob, ...]:
    kept: list[Blob] = []
    for blob in sorted(blobs, key=lambda b: -b.area_px):
        if all(
            math.hypot(blob.x_px - k.x_px, blob.y_px - k.y_px) >= min_separation_px for k in kept
        ):
            kept.append(blob)
    return tuple(kept)
