"""The rig's geometry, from the paper (DESIGN §1): the one home of each of these numbers.

Everything that needs one (the settings' section depths, the trial runner's defaults, the
twin, the camera renderer, the recording's scene, the dashboard through ``GET /api/rig/
geometry``) reads it from here. A real rig with other dimensions sets its own section depths
in the settings; the twin takes its own :class:`~cdmsense.sim.params.TwinParams`.
"""

from __future__ import annotations

CDM_LENGTH_MM = 102.14  # steerable length
CDM_NOTCHES = 26  # flexible joints along it
CDM_OUTER_DIAMETER_MM = 18.0
CDM_INNER_DIAMETER_MM = 12.0
# The wall channels the RFS slide in sit midway through the wall: the mean of the outer and
# inner radii from the neutral axis (7.5 mm), the lever of a bend on the encoders (DESIGN §1).
CHANNEL_OFFSET_MM = (CDM_OUTER_DIAMETER_MM + CDM_INNER_DIAMETER_MM) / 4
MARKER_NOTCHES: tuple[int, int, int, int, int] = (5, 10, 15, 20, 25)  # red markers, joints 1..5
RFS_ACTIVE_LENGTH_MM = 95.25  # Spectra Symbol FS-L-095
RFS_LENGTH_MM = 112.24
MAX_STEPS = 1440  # tendon actuator range, steps (0..MAX_STEPS)
TIP_RANGE_DEG = 90.0  # the tip bends -90..+90 degrees

NOTCH_PITCH_MM = CDM_LENGTH_MM / CDM_NOTCHES


def marker_depth_mm(notch: int) -> float:
    """How far from the base the centre of ``notch`` (1 = most proximal) lies, mm."""
    return (notch - 0.5) * NOTCH_PITCH_MM


# The RFS tip depth for sections 1..5 (mm): the centres of the notches carrying the markers of
# joints 1..5, where the paper's sensors are placed for a trial.
SECTION_DEPTHS_MM: tuple[float, float, float, float, float] = (
    round(marker_depth_mm(MARKER_NOTCHES[0]), 3), round(marker_depth_mm(MARKER_NOTCHES[1]), 3),
    round(marker_depth_mm(MARKER_NOTCHES[2]), 3), round(marker_depth_mm(MARKER_NOTCHES[3]), 3),
    round(marker_depth_mm(MARKER_NOTCHES[4]), 3),
)
