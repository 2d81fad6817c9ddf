"""Drawing an observation onto its frame for the dashboard's snapshot and stream."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from cdmsense.vision.observation import MarkerObservation
from cdmsense.vision.tool_frame import CameraModel, ToolFrame

_OK_BGR = (40, 230, 255)
_FLAG_BGR = (0, 0, 255)
_BASE_BGR = (255, 220, 0)
_X_AXIS_BGR = (255, 0, 255)
_Y_AXIS_BGR = (255, 255, 255)
_AXIS_MM = 10.0  # short of joint 1 (about 20 mm out) and the blue pair (13 mm across)


def draw_observation(
    image: NDArray[np.uint8],
    observation: MarkerObservation,
    camera: CameraModel,
    frame: ToolFrame | None,
) -> NDArray[np.uint8]:
    out = image.copy()
    scale = max(1.0, out.shape[1] / 1920)
    thick = max(1, round(2 * scale))
    font = cv2.FONT_HERSHEY_SIMPLEX
    colour = _OK_BGR if observation.ok else _FLAG_BGR
    for n, (x, y) in enumerate(observation.red_px, start=1):
        centre = (round(x), round(y))
        cv2.circle(out, centre, round(24 * scale), colour, thick, cv2.LINE_AA)
        cv2.drawMarker(out, centre, colour, cv2.MARKER_CROSS, round(14 * scale), 1, cv2.LINE_AA)
        label = str(n) if observation.ok else "?"
        cv2.putText(
            out,
            label,
            (centre[0] + round(34 * scale), centre[1] - round(18 * scale)),
            font,
            1.1 * scale,
            colour,
            thick + 1,
            cv2.LINE_AA,
        )
    for x, y in observation.blue_px:
        cv2.circle(out, (round(x), round(y)), round(28 * scale), _BASE_BGR, thick, cv2.LINE_AA)
    if frame is not None:
        axes_mm = frame.to_plane(np.array([[0.0, 0.0], [_AXIS_MM, 0.0], [0.0, _AXIS_MM]]))
        o, x_end, y_end = (tuple(int(v) for v in np.round(p)) for p in camera.to_px(axes_mm))
        cv2.arrowedLine(out, o, x_end, _X_AXIS_BGR, thick + 1, cv2.LINE_AA, tipLength=0.15)
        cv2.arrowedLine(out, o, y_end, _Y_AXIS_BGR, thick + 1, cv2.LINE_AA, tipLength=0.15)
        for name, end, axis_bgr in (("x", x_end, _X_AXIS_BGR), ("y", y_end, _Y_AXIS_BGR)):
            at = (end[0] - round(8 * scale), end[1] - round(12 * scale))
            cv2.putText(out, name, at, font, 1.0 * scale, axis_bgr, thick + 1, cv2.LINE_AA)
    lines = [f"frame {observation.frame_seq}  t={observation.timestamp_s:.3f} s"]
    if observation.joints_mm is not None:
        lines += [
            f"J{n}: x={x:7.2f} y={y:7.2f} mm"
            for n, (x, y) in enumerate(observation.joints_mm, start=1)
        ]
    else:
        lines.append(f"FLAGGED: {observation.flag_reason}")
    for i, text in enumerate(lines):
        origin = (round(20 * scale), round((40 + 36 * i) * scale))
        cv2.putText(out, text, origin, font, 0.9 * scale, (0, 0, 0), thick + 3, cv2.LINE_AA)
        cv2.putText(out, text, origin, font, 0.9 * scale, (255, 255, 255), thick, cv2.LINE_AA)
    return out
