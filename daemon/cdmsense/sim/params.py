"""Every number of the digital twin in one frozen, seeded record.

The defaults are the paper's rig (``paper/sliding-rfs-shape-sensing.tex``, DESIGN §1) where the
paper gives a number, and plausible values for the things it only describes qualitatively
(hysteresis, drift, noise). ``docs/simulator.md`` explains each field. Two twins built from equal
``TwinParams`` and driven by the same commands on the same clock produce identical data.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

from cdmsense import geometry

N_MARKERS = 5
PROFILES = ("realistic", "clean", "paper")
# The lab's rig of the realistic profile: its sensor units, backlash and channels.
REALISTIC_RIG_SEED = 1


@dataclass(frozen=True, slots=True)
class TwinParams:
    """The physical and firmware parameters of the twin (lengths in mm, times in s)."""

    seed: int = 0

    # --- CDM geometry (paper §II-A) -----------------------------------------------------
    cdm_length_mm: float = geometry.CDM_LENGTH_MM
    n_notches: int = geometry.CDM_NOTCHES
    outer_diameter_mm: float = geometry.CDM_OUTER_DIAMETER_MM
    inner_diameter_mm: float = geometry.CDM_INNER_DIAMETER_MM
    # Notch numbers (1 = most proximal) carrying the red markers of joints 1..5.
    marker_notches: tuple[int, ...] = geometry.MARKER_NOTCHES

    # --- actuation -------------------------------------------------------------------------
    max_steps: int = geometry.MAX_STEPS
    tip_range_deg: float = geometry.TIP_RANGE_DEG  # A at max_steps bends the tip to +this
    actuator_speed_steps_s: float = 400.0
    # Share of bending taken by the most distal notch relative to the most proximal one, minus 1:
    # 1.5 makes the tip notch bend 2.5 times as much as the base notch (a C-shape, not an arc).
    distal_gain: float = 1.5
    # Tendon-to-angle nonlinearity f(u) = u (1 + c - c|u|): the first steps bend more than the last.
    stiffening: float = 0.25

    # --- friction hysteresis (tendon/notch friction, grows with tension and toward the tip) ---
    hysteresis_base: float = 0.02  # play of notch 1 as a fraction of the drive, at pretension 1
    hysteresis_tip: float = 0.07  # play of the last notch, at pretension 1
    pretension: float = 1.0  # tendon pretension relative to the paper's set-up (0 = slack)
    pretension_sensitivity: float = 1.0  # play scales with (1 + s) / (1 + s * pretension)

    # --- RFS (Spectra Symbol FS-L-095) ----------------------------------------------------
    rfs_active_length_mm: float = geometry.RFS_ACTIVE_LENGTH_MM
    rfs_length_mm: float = geometry.RFS_LENGTH_MM
    rfs_flat_ohm: float = 10_000.0
    rfs_own_gain_per_rad: float = 2.0  # relative resistance rise per rad bent toward its side
    rfs_own_quad_per_rad2: float = 0.4  # and its square term (the sensor stiffens into cracks)
    rfs_other_gain_per_rad: float = 0.06  # bending away from its side barely changes it
    rfs_hysteresis_rad: float = 0.015  # play of the sensor's own response (about 0.9°)
    rfs_creep_fraction: float = 0.08  # share of a resistance change that arrives slowly
    rfs_creep_tau_s: float = 2.5  # first-order relaxation time constant of that share
    divider_ohm: float = 10_000.0
    adc_max: int = 1023
    adc_noise_lsb: float = 1.5  # standard deviation of one ADC read
    oversample: int = 4  # the firmware averages this many reads per sample
    # Wall channels sit at this distance from the neutral axis: mean of the OD and ID radii.
    channel_offset_mm: float = geometry.CHANNEL_OFFSET_MM

    # --- encoders and racks ---------------------------------------------------------------
    mm_per_count: float = 0.02
    slide: bool = True  # motorised racks; False = racks moved by hand
    # A home (limit) switch per motorised rack, closed with the rack at its retracted end stop
    # (the sensor tip at the CDM base): the ``home`` capability, HOME drives the rack there and
    # makes that encoder count 0 (docs/protocol.md; firmware/README.md for the wiring).
    home_switch: bool = True
    rack_speed_mm_s: float = 10.0

    # --- firmware -------------------------------------------------------------------------
    sample_rate_hz: int = 20
    watchdog_s: float = 2.0
    firmware_name: str = "CDMSense-Twin"
    firmware_version: str = "1.0.0"
    # The ``arm`` capability: after a restart that lost its counts, motion waits for the host's
    # ARM (docs/protocol.md, "Resets"). Off: firmware from before it, which moves at once.
    arm: bool = True

    # --- trial-to-trial imperfections (all 0 by default: a perfectly repeatable rig) ---------
    # Drawn afresh each time the racks are placed (SLIDE or by hand: the start of every trial)
    # from their own generator, seeded from ``seed``; see :meth:`paper_conditions`.
    rfs_offset_sigma: float = 0.0  # SD of the flat resistance's relative offset per placement
    rfs_drift_sigma_per_s: float = 0.0  # SD of a per-placement linear drift (relative per s)
    hysteresis_trial_sigma: float = 0.0  # SD of a per-placement scale of the friction play
    placement_sigma_mm: float = 0.0  # SD of the sensor tip's offset from where its rack reads

    # --- camera ground truth (used by ``sim-dataset``'s world truth, not by the physics) -----
    camera_noise_mm: float = 0.13 / 10.37  # SD per frame and axis: 0.13 px at 10.37 px/mm

    # --- the realistic profile (:meth:`realistic`; every field neutral here: the clean twin) --
    # The rig: the units it is built from, drawn once from ``rig_seed`` (None: all nominal).
    rig_seed: int | None = None
    # "angle": R from the total bend under the active length (the clean twin's response).
    # "strain": R from the ink's strain, notch by notch (a linear and a quadratic part), with
    # per-unit gains; see rfs.py and docs/simulator.md for the sources.
    rfs_model: Literal["angle", "strain"] = "angle"
    rfs_flat_tolerance: float = 0.0  # flat R of a unit uniform in rfs_flat_ohm * (1 ± this)
    # Relative rise per rad of an even own-side bend of the active length, per unit (uniform).
    rfs_strain_gain_range: tuple[float, float] = (0.55, 0.55)
    # Relative rise per rad² of one notch's bend (the ink's convex response to curvature).
    rfs_strain_quad_range: tuple[float, float] = (0.0, 0.0)
    # Relative change per rad of bend away from the sensor's side (ink in compression).
    rfs_compression_gain_range: tuple[float, float] = (0.0, 0.0)
    # The part of the active length outside the CDM (between its base and the rack) lies with
    # a small, random bend in its guide's clearance: SD (rad) for the whole active length
    # outside, drawn per placement and scaled by the share that is outside.
    rfs_tail_bend_sigma_rad: float = 0.0
    # A replaced sensor unit (``sim-dataset --rfs-unit``): the flat resistance and the bend
    # response of the sensors in ``rfs_unit_sensors`` ("L", "R" or "LR") times these factors
    # (flat, bend) against the unit the rig would otherwise have; (1, 1) = the rig's own units.
    rfs_unit_scale: tuple[float, float] = (1.0, 1.0)
    rfs_unit_sensors: str = "LR"
    # A second, slow creep: this share of a change overshoots and relaxes with this time constant.
    rfs_slow_creep_fraction: float = 0.0
    rfs_slow_creep_tau_s: float = 60.0
    # Rack and pinion: backlash (dead band on reversal), mm, uniform per rack.
    backlash_range_mm: tuple[float, float] = (0.0, 0.0)
    # Where the strip rides in its 1.8 mm channel: half the clearance (0.65 mm: a 0.5 mm strip
    # in a 1.8 mm channel). At rest a unit sits at a per-unit draw within it; pushed (the bend
    # growing) it moves channel_wall_share of the clearance toward the wall nearer the neutral
    # axis, pulled (the bend shrinking) toward the other, over channel_wall_transition_rad.
    channel_play_mm: float = 0.0
    channel_wall_share: float = 0.0
    channel_wall_transition_rad: float = 0.1
    # Friction of the strip in its channel against the compliance of strip and rack: the rack
    # lags the channel's length change by this band (mm) plus its growth per rad of bend up to
    # the tip; it breaks loose at stick_slip_ratio times the band (stick-slip).
    rack_friction_mm: float = 0.0
    rack_friction_per_rad_mm: float = 0.0
    stick_slip_ratio: float = 1.0
    # Share of the channel's length change the rack does not travel (the strip gives way in
    # its channel under the drag of rack, pinion and encoder), times the trial's friction.
    rack_travel_loss: float = 0.0
    # Lost motion of the strip outside the CDM: pushed back out of a shortening channel, the
    # free strip between the CDM's base and its rack bows in its guide's clearance and takes
    # up part of the push (a push-pull cable's compression lost motion, growing with the
    # free length). Per placement each rack draws a loss uniform in this range, per unit of
    # free length (rfs_length_mm - depth, as a share of rfs_length_mm).
    strip_buckle_loss_range: tuple[float, float] = (0.0, 0.0)
    # Its lost motion when pulled: slid in against the friction of its channel, the free strip
    # is left bowed in its guide with a slack that a pull takes up before the rack moves (a
    # push-pull cable's lost motion in tension). Per placement and rack, a loss uniform in this
    # range times 4 f (1 - f), f the free share: the slide's push grows with the inserted
    # length, the strip's give with the free one (encoders.py, RackEncoder.slack_share).
    strip_slack_loss_range: tuple[float, float] = (0.0, 0.0)
    # The sensor's free end cuts the curve of its channel: a strip pushed into a curved channel
    # with clearance runs straight from where it last touches the channel's path until it meets
    # the far wall, sqrt(2 c R) mm at a local radius R, and that run of the ink does not bend
    # (rfs.py, tip_run_mm). c is the lateral room the run has, drawn per placement uniform in
    # this range (mm); the channel's clearance bounds it (1.3 mm: a 0.5 mm strip, 1.8 mm channel).
    rfs_tip_clearance_range_mm: tuple[float, float] = (0.0, 0.0)
    # The trial: drawn at every placement of the racks from the campaign seed.
    distal_gain_sigma: float = 0.0  # SD of the trial's distal gain around distal_gain
    pretension_sigma: float = 0.0  # SD of the trial's pretension around pretension
    stiffness_sigma: float = 0.0  # SD of a scale on every notch's stiffness (external loads)
    # External loads (out-of-family sets): a force at the tip, N in the tool frame, fixed part
    # plus a per-trial normal draw; and a rigid block (x0, x1, y_wall mm) beside the straight
    # body whose wall it may not cross (S-shapes).
    tip_load_n: tuple[float, float] = (0.0, 0.0)
    tip_load_sigma_n: float = 0.0
    obstacle_mm: tuple[float, ...] = ()
    # Moment of the tendon at full drive, N·mm: sets the notches' stiffness against loads.
    tendon_moment_nmm: float = 300.0
    # Camera truth errors beyond white noise (sim/camera_truth.py), mm.
    camera_lighting_bias_mm: float = 0.0  # marker centroid pulled toward the light
    camera_distortion_residual_mm: float = 0.0  # lens residual after calibration, field edge
    camera_base_jitter: bool = False  # the tool frame from the noisy blue pair, per frame

    # Longest integration step while something moves; nothing is integrated when all is still.
    max_substep_s: float = field(default=0.005, repr=False)

    def __post_init__(self) -> None:
        if self.n_notches < 1 or self.cdm_length_mm <= 0:
            raise ValueError("the CDM needs at least one notch and a positive length")
        if len(self.marker_notches) != N_MARKERS:
            raise ValueError(f"need {N_MARKERS} marker notches, got {self.marker_notches}")
        if any(not 1 <= n <= self.n_notches for n in self.marker_notches):
            raise ValueError(f"marker notches {self.marker_notches} outside 1..{self.n_notches}")
        if list(self.marker_notches) != sorted(set(self.marker_notches)):
            raise ValueError("marker notches must increase from base to tip")
        if not (math.isfinite(self.actuator_speed_steps_s) and self.actuator_speed_steps_s > 0):
            raise ValueError("actuator speed must be finite and positive")
        if not (math.isfinite(self.rack_speed_mm_s) and self.rack_speed_mm_s > 0):
            raise ValueError("rack speed must be finite and positive")
        if not 0 <= self.stiffening < 1:
            raise ValueError("stiffening must be in [0, 1) to keep the bend monotonic")
        if self.pretension < 0:
            raise ValueError("pretension cannot be negative")
        if max(self.notch_play) >= 0.5:
            raise ValueError("hysteresis play must stay below 0.5 of the drive")
        if self.oversample < 1 or self.mm_per_count <= 0 or self.max_steps < 1:
            raise ValueError("oversample, mm_per_count and max_steps must be positive")
        if not 1 <= self.sample_rate_hz <= 500:
            raise ValueError("sample rate must be 1..500 Hz")
        imperfections = (self.rfs_offset_sigma, self.rfs_drift_sigma_per_s,
                         self.hysteresis_trial_sigma, self.placement_sigma_mm,
                         self.camera_noise_mm, self.rfs_flat_tolerance,
                         self.rfs_slow_creep_fraction, self.channel_play_mm,
                         self.rfs_tail_bend_sigma_rad, self.channel_wall_share,
                         self.rack_friction_mm, self.rack_friction_per_rad_mm,
                         self.rack_travel_loss,
                         self.distal_gain_sigma, self.pretension_sigma, self.stiffness_sigma,
                         self.tip_load_sigma_n, self.camera_lighting_bias_mm,
                         self.camera_distortion_residual_mm, *self.backlash_range_mm,
                         *self.strip_buckle_loss_range, *self.strip_slack_loss_range,
                         *self.rfs_tip_clearance_range_mm)
        if any(not (math.isfinite(v) and v >= 0) for v in imperfections):
            raise ValueError("noise and trial-to-trial sigmas must be finite and >= 0")
        if self.rfs_tip_clearance_range_mm[1] > 1.3:
            raise ValueError("rfs_tip_clearance_range_mm cannot exceed the channel's 1.3 mm "
                             "clearance")
        if max(self.strip_buckle_loss_range[1], self.strip_slack_loss_range[1]) > 0.9:
            raise ValueError("strip_buckle_loss_range and strip_slack_loss_range must stay "
                             "within [0, 0.9]")
        if not 0 <= self.rfs_flat_tolerance < 1 or self.stick_slip_ratio < 1:
            raise ValueError("rfs_flat_tolerance must be in [0, 1), stick_slip_ratio >= 1")
        for lo, hi in (self.rfs_strain_gain_range, self.rfs_strain_quad_range,
                       self.rfs_compression_gain_range, self.backlash_range_mm,
                       self.strip_buckle_loss_range, self.strip_slack_loss_range,
                       self.rfs_tip_clearance_range_mm):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise ValueError(f"range ({lo}, {hi}) must be finite with low <= high")
        if self.obstacle_mm and (len(self.obstacle_mm) != 3 or self.obstacle_mm[2] == 0
                                 or self.obstacle_mm[0] >= self.obstacle_mm[1]):
            raise ValueError("obstacle_mm is (x0, x1, y_wall) in mm with x0 < x1 and a wall "
                             "off the axis, or () for none")
        if self.channel_wall_share > 1 or self.channel_wall_transition_rad <= 0:
            raise ValueError("channel_wall_share is at most 1; the transition must be > 0")
        if not (math.isfinite(self.tendon_moment_nmm) and self.tendon_moment_nmm > 0):
            raise ValueError("tendon_moment_nmm must be finite and positive")
        if len(self.rfs_unit_scale) != 2 or not all(
                math.isfinite(v) and 0.2 <= v <= 5.0 for v in self.rfs_unit_scale):
            raise ValueError("rfs_unit_scale is (flat, bend), each a factor in [0.2, 5]")
        if self.rfs_unit_sensors not in ("L", "R", "LR"):
            raise ValueError("rfs_unit_sensors is L, R or LR")

    @classmethod
    def paper_conditions(cls, seed: int = 0, **overrides: object) -> TwinParams:
        """The twin with the imperfections the paper's rig plausibly has (defaults untouched).

        The defaults are a perfectly repeatable rig with only ADC noise, encoder quantisation
        and the camera's calibration residual. This preset raises each imperfection to a
        plausible level for the real bench (``docs/training.md``, "Under the paper's
        conditions", has the table):

        ==========================  ==========  ================================================
        knob                        value       why
        ==========================  ==========  ================================================
        ``adc_noise_lsb``           3.0         an Arduino 10-bit ADC on a flex-sensor divider
                                                with motor drivers nearby: 2-4 LSB per read
        ``rfs_offset_sigma``        0.015       the flat reading of an FS-L-095 shifts by a few
                                                per cent when the strip re-seats in its channel
                                                (sliding, temperature): 1.5 % = 3.8 LSB at flat
        ``rfs_drift_sigma_per_s``   2e-5        slow baseline creep during a 5-min trial: about
                                                0.6 % (1.5 LSB) over a trial, the paper's
                                                "RFS drifting"
        ``hysteresis_trial_sigma``  0.2         tendon-notch friction varies from trial to trial
                                                (lubrication, wear, re-tensioning): ±20 %
        ``placement_sigma_mm``      0.25        the strip's seat in the rack: the tip sits
                                                0.25 mm (SD) off the encoder's depth per trial
        ``camera_noise_mm``         0.08        marker centroids under real lighting: ~0.8 px at
                                                10.37 px/mm, 6x the 0.13 px reprojection error
        ==========================  ==========  ================================================
        """
        values: dict[str, object] = {
            "seed": seed,
            "adc_noise_lsb": 3.0,
            "rfs_offset_sigma": 0.015,
            "rfs_drift_sigma_per_s": 2e-5,
            "hysteresis_trial_sigma": 0.2,
            "placement_sigma_mm": 0.25,
            "camera_noise_mm": 0.08,
        }
        values.update(overrides)
        return dataclasses.replace(cls(), **values)  # type: ignore[arg-type]

    @classmethod
    def realistic(cls, seed: int = 0, rig_seed: int = REALISTIC_RIG_SEED,
                  **overrides: object) -> TwinParams:
        """The calibrated profile: a twin on which the method is as hard as on the paper's rig.

        Every imperfection is physical and sourced or reasoned in ``docs/simulator.md``
        ("The realistic profile"); the rig (its sensor units, backlash, channels) comes from
        ``rig_seed`` and stays the same from campaign to campaign, as a lab's rig does, while
        ``seed`` draws the campaign (its trials' curvature, friction, re-seating, noise). The
        calibration (which knobs, why, the resulting Table I) is in ``docs/training.md``.
        """
        values: dict[str, object] = dict(REALISTIC)
        values.update({"seed": seed, "rig_seed": rig_seed})
        values.update(overrides)
        return dataclasses.replace(cls(), **values)  # type: ignore[arg-type]

    @classmethod
    def clean(cls, seed: int = 0, **overrides: object) -> TwinParams:
        """The clean twin: nominal units, no backlash, friction scatter or drift (fast tests)."""
        return dataclasses.replace(cls(), seed=seed, **overrides)  # type: ignore[arg-type]

    @classmethod
    def profile(cls, name: str, seed: int = 0, **overrides: object) -> TwinParams:
        """``realistic`` (the default everywhere a user starts the twin), ``clean`` or ``paper``
        (the earlier :meth:`paper_conditions`)."""
        if name == "realistic":
            return cls.realistic(seed, **overrides)  # type: ignore[arg-type]
        if name == "clean":
            return cls.clean(seed, **overrides)
        if name == "paper":
            return cls.paper_conditions(seed, **overrides)
        raise ValueError(f"unknown twin profile {name!r}: realistic, clean or paper")

    @property
    def has_trial_variation(self) -> bool:
        """Any trial-to-trial imperfection switched on (the world then draws per placement)."""
        return (self.rfs_offset_sigma > 0 or self.rfs_drift_sigma_per_s > 0
                or self.rfs_tail_bend_sigma_rad > 0
                or self.hysteresis_trial_sigma > 0 or self.placement_sigma_mm > 0
                or self.distal_gain_sigma > 0 or self.pretension_sigma > 0
                or self.stiffness_sigma > 0 or self.tip_load_sigma_n > 0
                or self.strip_buckle_loss_range[1] > 0 or self.strip_slack_loss_range[1] > 0
                or self.rfs_tip_clearance_range_mm[1] > 0)

    @property
    def has_loads(self) -> bool:
        """A tip load or an obstacle can act (the kinematics then solve for the loads)."""
        return bool(self.obstacle_mm) or self.tip_load_sigma_n > 0 or any(self.tip_load_n)

    # --- derived quantities -----------------------------------------------------------------

    def rfs_unit_factors(self, side: str) -> tuple[float, float]:
        """``(flat, bend)`` factors of the sensor on ``side`` against the rig's own unit."""
        return self.rfs_unit_scale if side in self.rfs_unit_sensors else (1.0, 1.0)

    @property
    def notch_length_mm(self) -> float:
        """Arc length of one notch along the neutral axis."""
        return self.cdm_length_mm / self.n_notches

    @property
    def notch_weights(self) -> tuple[float, ...]:
        """Share of the tip angle each notch (base first) carries; sums to 1."""
        n = self.n_notches
        raw = [1.0 + self.distal_gain * (i / (n - 1) if n > 1 else 0.0) for i in range(n)]
        total = sum(raw)
        return tuple(w / total for w in raw)

    @property
    def notch_play(self) -> tuple[float, ...]:
        """Per-notch play (fraction of the drive per unit drive), base first."""
        n = self.n_notches
        s = self.pretension_sensitivity
        scale = (1.0 + s) / (1.0 + s * self.pretension)
        return tuple(
            scale
            * (self.hysteresis_base
               + (self.hysteresis_tip - self.hysteresis_base) * (i / (n - 1) if n > 1 else 1.0))
            for i in range(n)
        )

    def marker_arc_mm(self, k: int) -> float:
        """Arc length from the base to the marker of joint ``k`` (1..5): mid-notch."""
        if not 1 <= k <= N_MARKERS:
            raise ValueError(f"joint {k} outside 1..{N_MARKERS}")
        return (self.marker_notches[k - 1] - 0.5) * self.notch_length_mm

    def section_depth_counts(self, k: int) -> int:
        """Encoder reading that puts an RFS tip at the marker of joint ``k`` with the CDM straight.

        Encoders read 0 with the sensor tip at the CDM base (as at boot, or after ZERO there).
        """
        return round(self.marker_arc_mm(k) / self.mm_per_count)

    @property
    def max_depth_counts(self) -> int:
        """Encoder reading of a sensor tip at the CDM tip (the channel's end), CDM straight."""
        return math.floor(self.cdm_length_mm / self.mm_per_count)

    @property
    def caps(self) -> tuple[str, ...]:
        """Capabilities announced in HELLO."""
        racks: tuple[str, ...] = ()
        if self.slide:
            racks = ("slide", "home") if self.home_switch else ("slide",)
        return (*racks, "arm") if self.arm else racks


# The calibrated realistic profile (docs/simulator.md "The realistic profile", docs/training.md
# "Calibration"): every value with its source or reason there.
REALISTIC: dict[str, object] = {
    "rfs_model": "strain",
    "rfs_flat_tolerance": 0.30,
    "rfs_strain_gain_range": (0.35, 0.65),
    "rfs_strain_quad_range": (0.2, 0.6),
    "rfs_compression_gain_range": (-0.05, 0.05),
    "rfs_creep_fraction": 0.05,
    "rfs_creep_tau_s": 3.0,
    "rfs_slow_creep_fraction": 0.05,
    "adc_noise_lsb": 2.0,
    "rfs_offset_sigma": 0.003,
    "rfs_drift_sigma_per_s": 1.5e-5,
    "backlash_range_mm": (0.1, 0.5),
    "channel_play_mm": 0.65,
    "channel_wall_share": 0.4,
    "rack_friction_mm": 0.1,
    "rack_friction_per_rad_mm": 0.1,
    "stick_slip_ratio": 1.4,
    "rack_travel_loss": 0.08,
    "strip_buckle_loss_range": (0.2, 0.8),
    "strip_slack_loss_range": (0.1, 0.5),
    "hysteresis_trial_sigma": 0.2,
    "distal_gain_sigma": 0.15,
    "pretension_sigma": 0.15,
    "stiffness_sigma": 0.1,
    "placement_sigma_mm": 0.25,
    "camera_noise_mm": 0.03,
    "camera_lighting_bias_mm": 0.05,
    "camera_distortion_residual_mm": 0.05,
    "camera_base_jitter": True,
}
