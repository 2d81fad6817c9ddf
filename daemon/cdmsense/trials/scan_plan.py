"""The step plan of a ``scan`` trial: the bend held at a few levels, the racks sweeping the depth.

Per direction, the tendon goes to ``scan_levels`` levels rising to ``max_steps`` (each a whole
number of ``increment``); at each level it is held while both racks step down the channel from
``scan_min_mm`` to ``scan_max_mm`` and back (``scan_depths`` depths each way, the turning depth
once), a row at every depth; a last row brings the tendon back to 0 at the shallowest depth. The
four are fields of the trial's spec (:class:`~cdmsense.trials.spec.StepParams`, validated);
their defaults are the constants below (4 levels, 12 depths, 1..86 mm), which the shipped
reading model was fitted on.

The depths are the encoders' readings (SLIDE is closed-loop on them). The deepest is short of
the body's end: with a bend ``Θ`` the sensor tips sit ``offset · Θ`` (up to about 12 mm on
this CDM) off the reading, and a rack driven past the channel's end is a failed trial.
"""

from __future__ import annotations

from cdmsense.trials.spec import ACTUATOR_FOR, Phase, Step, StepParams

SCAN_LEVELS = 4  # bend levels per direction
SCAN_DEPTHS = 12  # depths per sweep one way
SCAN_MIN_MM = 1.0  # shallowest depth: next to nothing of the sensor inside the body
SCAN_MAX_MM = 86.0  # deepest depth (encoder reading), clear of the channel's end when bent


def scan_depths_mm(n: int = SCAN_DEPTHS, lo: float = SCAN_MIN_MM,
                   hi: float = SCAN_MAX_MM) -> list[float]:
    """One sweep down and back: ``n`` evenly spaced depths, then back up (``2n - 1`` depths)."""
    down = [round(lo + (hi - lo) * i / (n - 1), 3) for i in range(n)]
    return down + down[-2::-1]


def scan_levels(spec: StepParams) -> list[int]:
    """The held tendon targets of one direction, steps (distinct, rising, > 0):
    ``spec.scan_levels`` of them (``SCAN_LEVELS`` by default)."""
    inc = spec.increment
    levels = spec.scan_levels
    out: list[int] = []
    for k in range(1, levels + 1):
        target = max(inc, round(spec.max_steps * k / levels / inc) * inc)
        if not out or target > out[-1]:
            out.append(min(target, spec.max_steps))
    return out


def scan_steps(spec: StepParams) -> list[Step]:
    """Every row of a scan trial in order (see the module's docstring)."""
    steps: list[Step] = []
    sweep = scan_depths_mm(spec.scan_depths, spec.scan_min_mm, spec.scan_max_mm)
    for direction in spec.directions:
        actuator = ACTUATOR_FOR[direction]
        for target in scan_levels(spec):
            for depth in sweep:
                steps.append(Step(len(steps), direction, "bend", actuator, target, depth))
        back: Phase = "straighten"
        steps.append(Step(len(steps), direction, back, actuator, 0, sweep[-1]))
    return steps
