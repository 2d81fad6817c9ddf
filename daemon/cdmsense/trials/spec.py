"""What a trial and a campaign are asked to do: validated pydantic specs, and the step plan.

A trial's ``pattern`` says how the tendon moves (per direction, in ``increment`` steps):

* ``paper`` (the default): the paper's loop, bend 0..max, then straighten back to 0;
* ``partial``: partial cycles, 0 up to a random peak and back to 0, repeated;
* ``reversals``: a zig-zag with reversals at random depths, ending at 0;
* ``holds``: the paper's loop with holds (the same target for several rows) at random depths;
* ``scan``: the tendon set and held at a few bend levels; at each level the racks sweep the
  channel's depth range and back (a row per depth; needs motorised racks, capability
  ``slide``), for scan fusion of the whole shape (:mod:`cdmsense.trials.scan_plan`).

The random depths come from ``pattern_seed`` (a campaign gives each trial its own), so a plan
is the same every time it is computed (a resumed trial continues the same plan). ``mixed``, for
campaigns only, cycles the trials of each repeat through the four patterns.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cdmsense.geometry import CDM_LENGTH_MM, MAX_STEPS, SECTION_DEPTHS_MM
from cdmsense.jsontypes import JsonFloat, JsonInt
from cdmsense.protocol import Actuator

Direction = Literal["positive", "negative", "both"]
SingleDirection = Literal["positive", "negative"]
Phase = Literal["bend", "straighten"]
Pattern = Literal["paper", "partial", "reversals", "holds", "scan"]
CampaignPattern = Literal["paper", "partial", "reversals", "holds", "mixed", "scan"]
PATTERNS: tuple[Pattern, ...] = ("paper", "partial", "reversals", "holds")
HOLD_ROWS = 6  # rows of one hold (the same target): creep and drift at rest

SECTIONS = (1, 2, 3, 4, 5)
# A trial's own depth (``depth_mm``) lies in the channel: from the CDM's base to its tip, mm.
MIN_DEPTH_MM = 0.0
MAX_DEPTH_MM = CDM_LENGTH_MM
# ``depths: uniform`` draws over the body's marked range: joint 1's depth .. joint 5's, where
# the camera's joints label the body's point at the sensors' depth.
UNIFORM_DEPTH_RANGE_MM = (SECTION_DEPTHS_MM[0], SECTION_DEPTHS_MM[-1])
DepthMm = Annotated[JsonFloat, Field(ge=MIN_DEPTH_MM, le=MAX_DEPTH_MM, allow_inf_nan=False)]


def nearest_section(depth_mm: float) -> int:
    """The section (1..5) whose depth is nearest ``depth_mm``."""
    return min(SECTIONS, key=lambda k: abs(SECTION_DEPTHS_MM[k - 1] - depth_mm))
ACTUATOR_FOR: dict[SingleDirection, Actuator] = {"positive": "A", "negative": "B"}


class StepParams(BaseModel):
    """The parameters of the bend-and-straighten protocol shared by trials and campaigns."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    direction: Direction = Field(
        "both", description="positive bends with actuator A, negative with B, both does A then B")
    # Declared before max_steps so that max_steps can be checked against it.
    increment: Annotated[JsonInt, Field(ge=1, le=100)] = Field(
        10, description="steps between rows (1..100)")
    max_steps: Annotated[JsonInt, Field(ge=10, le=MAX_STEPS, validate_default=True)] = Field(
        MAX_STEPS, description="peak tendon displacement, steps (10..1440, multiple of increment)")
    settle_s: Annotated[JsonFloat, Field(ge=0, le=10, allow_inf_nan=False)] = Field(
        0.5, description="stabilisation after each DONE before sampling, s (0..10)")
    samples_per_step: Annotated[JsonInt, Field(ge=1, le=200)] = Field(
        10, description="serial samples averaged per row (1..200)")
    frames_per_step: Annotated[JsonInt, Field(ge=0, le=30)] = Field(
        5, description="camera frames averaged per row (0..30; 0 records no ground truth)")
    pattern: CampaignPattern = Field(
        "paper", description="tendon motion: paper (0..max..0), partial (partial cycles), "
        "reversals (at random depths), holds (the loop with holds), scan (bend held, racks "
        "sweep the depth range); mixed (campaigns only)")
    pattern_seed: Annotated[JsonInt, Field(ge=0, le=2**31 - 1)] = Field(
        0, description="seed of the random depths of partial, reversals and holds")
    # The scan pattern's plan (trials/scan_plan.py; ignored by the other patterns).
    scan_levels: Annotated[JsonInt, Field(ge=1, le=12)] = Field(
        4, description="scan: bend levels per direction, rising to max_steps (1..12)")
    scan_depths: Annotated[JsonInt, Field(ge=2, le=40)] = Field(
        12, description="scan: depths per sweep one way, evenly spaced (2..40)")
    scan_min_mm: Annotated[JsonFloat, Field(ge=0, le=50, allow_inf_nan=False)] = Field(
        1.0, description="scan: the shallowest depth (encoder reading), mm (0..50); the "
        "reading model's baseline is a sweep's reading there, so keep it near nothing inside")
    scan_max_mm: Annotated[JsonFloat, Field(ge=1, le=90, allow_inf_nan=False)] = Field(
        86.0, description="scan: the deepest depth (encoder reading), mm (1..90, above "
        "scan_min_mm); bent, a sensor tip sits up to ~12 mm beyond its reading, and the body "
        f"ends at {CDM_LENGTH_MM:g} mm")

    @model_validator(mode="after")
    def _scan_range(self) -> StepParams:
        if self.scan_max_mm <= self.scan_min_mm:
            raise ValueError(f"scan_max_mm ({self.scan_max_mm:g}) must be deeper than "
                             f"scan_min_mm ({self.scan_min_mm:g})")
        return self

    @field_validator("max_steps")
    @classmethod
    def _multiple_of_increment(cls, value: int, info: ValidationInfo) -> int:
        increment = info.data.get("increment")
        if isinstance(increment, int) and value % increment:
            raise ValueError(f"max_steps ({value}) must be a multiple of increment ({increment})")
        return value

    @property
    def directions(self) -> tuple[SingleDirection, ...]:
        return ("positive", "negative") if self.direction == "both" else (self.direction,)

    @property
    def rows_per_direction(self) -> int:
        """Rows of one direction; the paper's loop: bend rows 0..max (max/increment + 1) plus
        straighten rows back to 0 (max/increment)."""
        if self.pattern in ("paper", "mixed"):
            return 2 * (self.max_steps // self.increment) + 1
        if self.pattern == "scan":
            return len(step_plan(self)) // len(self.directions)
        return _target_count(self, 0)

    @property
    def total_rows(self) -> int:
        if self.pattern in ("paper", "mixed"):
            return self.rows_per_direction * len(self.directions)
        if self.pattern == "scan":
            return len(step_plan(self))
        # Counted, not built: 200 trials of a few thousand rows were seconds on the loop.
        return sum(_target_count(self, i) for i in range(len(self.directions)))


class TrialSpec(StepParams):
    """One trial: the RFS at one section (or at ``depth_mm``), bend and straighten."""

    section: Annotated[JsonInt, Field(ge=1, le=5)] = Field(
        description="the CDM section (1 proximal .. 5 distal) the RFS slides to; with "
        "depth_mm it may be left out (then the section nearest that depth, a label only)")
    label: Annotated[str, Field(max_length=200)] = ""
    depth_offset_mm: Annotated[JsonFloat, Field(ge=-5, le=5, allow_inf_nan=False)] = Field(
        0.0, description="place the RFS this far beyond the section's depth, mm (-5..5); the "
        "rows are then labelled by arc length, the body's point at the sensors' depth")
    depth_mm: DepthMm | None = Field(
        None, description="the sensors' insertion depth for this trial, mm from the CDM's base "
        f"along the channel ({MIN_DEPTH_MM:g}..{MAX_DEPTH_MM:g}), instead of the section's "
        "depth; needs motorised racks (the rig's slide capability)")

    @model_validator(mode="before")
    @classmethod
    def _section_from_depth(cls, data: object) -> object:
        if (isinstance(data, dict) and data.get("section") is None
                and isinstance(data.get("depth_mm"), int | float)
                and not isinstance(data.get("depth_mm"), bool)):
            return {**data, "section": nearest_section(float(data["depth_mm"]))}
        return data

    @model_validator(mode="after")
    def _one_depth(self) -> TrialSpec:
        if self.depth_mm is not None and self.depth_offset_mm:
            raise ValueError("give depth_mm or depth_offset_mm, not both (depth_mm is the "
                             "sensors' whole depth)")
        return self

    @field_validator("pattern")
    @classmethod
    def _one_pattern(cls, value: str) -> str:
        if value == "mixed":
            raise ValueError("a trial has one pattern: paper, partial, reversals, holds or scan")
        return value

    def target_depth_mm(self, section_depths_mm: tuple[float, ...] | list[float]) -> float:
        """Where the sensors go for this trial, mm: ``depth_mm``, or the section's depth plus
        ``depth_offset_mm``."""
        if self.depth_mm is not None:
            return self.depth_mm
        return section_depths_mm[self.section - 1] + self.depth_offset_mm


class CampaignSpec(StepParams):
    """A list of trials run one after another; by default the paper's dataset.

    Without ``trials`` the campaign is ``repeats`` passes over ``sections`` (repeat-major: each
    pass slides the sensors through every section, so each repeat re-positions them), every
    trial with this campaign's step parameters. With ``trials`` it runs exactly those.
    """

    label: Annotated[str, Field(max_length=200)] = "paper dataset"
    notes: Annotated[str, Field(max_length=2000)] = Field(
        "", description="free text kept with the campaign and its archive's manifest")
    sections: Annotated[list[Annotated[JsonInt, Field(ge=1, le=5)]],
                        Field(min_length=1, max_length=5)] = Field(
        default_factory=lambda: list(SECTIONS), description="sections to visit, each 1..5")
    repeats: Annotated[JsonInt, Field(ge=1, le=20)] = Field(
        3, description="passes over the sections")
    trials: Annotated[list[TrialSpec] | None, Field(min_length=1, max_length=200)] = Field(
        None, description="explicit trials; overrides sections/repeats and the step parameters")
    depth_jitter_mm: Annotated[JsonFloat, Field(ge=0, le=5, allow_inf_nan=False)] = Field(
        0.0, description="place each trial's RFS up to this far (uniform, mm) from its "
        "section's depth (arc-length labels teach a model the window around a section)")
    depths: Literal["sections", "uniform"] | Annotated[
        list[DepthMm], Field(min_length=1, max_length=50)] = Field(
        "sections", description="where the sensors go: sections (each section's depth), "
        "uniform (each trial at a depth drawn uniformly over the body's marked range, "
        f"{UNIFORM_DEPTH_RANGE_MM[0]:g}..{UNIFORM_DEPTH_RANGE_MM[1]:g} mm, seeded by "
        "pattern_seed; one per section and repeat) or a list of depths in mm (each repeat "
        "visits every one); other than sections needs motorised racks")

    @property
    def needs_slide(self) -> bool:
        """Whether a trial of this campaign sits at its own depth (motorised racks only)."""
        return any(t.depth_mm is not None for t in self.trial_specs())

    @field_validator("sections")
    @classmethod
    def _distinct(cls, value: list[int]) -> list[int]:
        if len(set(value)) != len(value):
            raise ValueError("sections must not repeat (use repeats)")
        return value

    def trial_specs(self) -> list[TrialSpec]:
        if self.trials is not None:
            return list(self.trials)
        params = self.model_dump(include=set(StepParams.model_fields))
        out: list[TrialSpec] = []
        slots: list[tuple[int, float | None]] = (
            [(nearest_section(d), float(d)) for d in self.depths]
            if isinstance(self.depths, list) else [(k, None) for k in self.sections])
        for repeat in range(1, self.repeats + 1):
            for section, depth in slots:
                trial = dict(params)
                if self.depths == "uniform":
                    rng_depth = random.Random(self.pattern_seed * 104729 + 17 * len(out) + 1)
                    depth = round(rng_depth.uniform(*UNIFORM_DEPTH_RANGE_MM), 2)
                    section = nearest_section(depth)
                if depth is not None:
                    trial["depth_mm"] = depth
                if self.depth_jitter_mm > 0 and depth is None:
                    rng = random.Random(self.pattern_seed * 7919 + len(out))
                    trial["depth_offset_mm"] = round(
                        rng.uniform(-self.depth_jitter_mm, self.depth_jitter_mm), 2)
                if self.pattern != "paper":
                    # Each trial its own random depths; mixed: each repeat its own pattern.
                    trial["pattern_seed"] = (self.pattern_seed + len(out)) % 2**31
                    if self.pattern == "mixed":
                        trial["pattern"] = PATTERNS[(repeat - 1) % len(PATTERNS)]
                where = f"s{section}" if depth is None else f"d{depth:g}"
                out.append(TrialSpec(section=section, label=f"{self.label} {where} r{repeat}",
                                     **trial))
        return out


@dataclass(frozen=True, slots=True)
class Step:
    """One row to record: where the actuator goes and what the row will say."""

    index: int
    direction: SingleDirection
    phase: Phase
    actuator: Actuator
    target_steps: int
    # A scan row: the racks' depth (mm, the encoders' reading) the row is measured at.
    scan_depth_mm: float | None = None


def step_plan(spec: StepParams) -> list[Step]:
    """Every step of a trial in order, per direction (the paper's loop: bend 0..max, then
    straighten back to 0). A row is ``bend`` while the target rises (or holds after rising),
    ``straighten`` while it falls."""
    if spec.pattern == "scan":
        from cdmsense.trials.scan_plan import scan_steps

        return scan_steps(spec)
    steps: list[Step] = []
    for i, direction in enumerate(spec.directions):
        actuator = ACTUATOR_FOR[direction]
        phase: Phase = "bend"
        last = 0
        for target in _targets(spec, i):
            if target > last:
                phase = "bend"
            elif target < last:
                phase = "straighten"
            steps.append(Step(len(steps), direction, phase, actuator, target))
            last = target
    return steps


def _targets(spec: StepParams, direction_index: int) -> list[int]:
    """The tendon targets (steps) of one direction, in order."""
    inc = spec.increment
    n = spec.max_steps // inc
    loop = list(range(n + 1)) + list(range(n - 1, -1, -1))
    pattern = "paper" if spec.pattern == "mixed" else spec.pattern
    if pattern == "paper" or n < 2:
        return [k * inc for k in loop]
    rng = random.Random(spec.pattern_seed * 2 + direction_index)
    budget = len(loop)  # about the rows of the paper's loop
    levels: list[int] = [0]
    low = max(1, n // 5)
    if pattern == "partial":
        # Cycles to a fifth .. three fifths of the range: two or three fit the loop's rows.
        while (room := (budget - len(levels)) // 2) >= low:
            peak = rng.randint(low, min(max(low, 3 * n // 5), room))
            levels += list(range(1, peak + 1)) + list(range(peak - 1, -1, -1))
    elif pattern == "reversals":
        here = 0
        # Legs of at most half the range, each leaving room to come back to 0 in the budget.
        while (room := budget - len(levels) - here) >= 2 * low:
            up = rng.randint(here + 1, min(n, here + max(1, min(n // 2, room // 2))))
            levels += list(range(here + 1, up + 1))
            down = rng.randint(max(0, up - n // 2, up // 3), up - 1)
            levels += list(range(up - 1, down - 1, -1))
            here = down
        levels += list(range(here - 1, -1, -1))
    else:  # holds: the loop, holding at a few random levels on the way up and down
        holds = set(rng.sample(range(1, len(loop) - 1), k=min(4, len(loop) - 2)))
        levels = []
        for i, k in enumerate(loop):
            levels += [k] * (HOLD_ROWS if i in holds else 1)
    return [k * inc for k in levels]


def _target_count(spec: StepParams, direction_index: int) -> int:
    """``len(_targets(spec, direction_index))`` without building the list: the same draws
    from the same seed, lengths instead of lists (a request's plan is counted on the event
    loop; ``tests/unit/trials`` checks it against :func:`_targets`)."""
    inc = spec.increment
    n = spec.max_steps // inc
    budget = 2 * n + 1  # the paper's loop
    pattern = "paper" if spec.pattern == "mixed" else spec.pattern
    if pattern == "paper" or n < 2:
        return budget
    if pattern == "holds":
        return budget + min(4, budget - 2) * (HOLD_ROWS - 1)
    rng = random.Random(spec.pattern_seed * 2 + direction_index)
    length = 1
    low = max(1, n // 5)
    if pattern == "partial":
        while (room := (budget - length) // 2) >= low:
            length += 2 * rng.randint(low, min(max(low, 3 * n // 5), room))
        return length
    here = 0  # reversals
    while (room := budget - length - here) >= 2 * low:
        up = rng.randint(here + 1, min(n, here + max(1, min(n // 2, room // 2))))
        down = rng.randint(max(0, up - n // 2, up // 3), up - 1)
        length += (up - here) + (up - down)
        here = down
    return length + here
