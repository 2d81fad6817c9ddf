"""A gear rack carrying one RFS, and the quadrature encoder that measures it (paper §II-D).

The sensor tip sits at arc length ``tip_depth_mm`` along the CDM (0 = the base). The wall channel
runs ``channel_offset_mm`` off the neutral axis, so when the CDM bends by ``Θ`` up to the tip the
channel up to the tip changes length by ``-σ·offset·Θ`` (σ = +1 for the left channel at +y: it is
on the concave side of positive bends and shortens). The strip is pushed back (or drawn in) by
that much, the rack follows and the encoder sees it: ``E = depth + ΔE`` with
``ΔE = -σ·offset·Θ(depth)``; ΔE_L and ΔE_R have opposite signs and grow with the bend. Counts are
quantised to the nearest count and relative to the last zeroing.

A motorised rack (``slide`` capability) is driven closed-loop on its own encoder at a finite speed
to a target count; without motors a test moves it "by hand" (instantaneously) to a reading.
"""

from __future__ import annotations

from collections.abc import Callable

from cdmsense.sim.params import TwinParams

# Given a tip depth (mm), the channel-length change ΔE (mm) the encoder adds to it.
DeltaE = Callable[[float], float]


class RackEncoder:
    """One rack: where its sensor tip is, where it is going, and what its encoder reads."""

    def __init__(self, params: TwinParams, start_depth_mm: float = 0.0) -> None:
        self._p = params
        self.tip_depth_mm = start_depth_mm
        self._zero_mm = 0.0
        # How far the sensor tip sits beyond where the rack's encoder puts it (the strip's seat
        # in the rack); 0 unless the world draws placement errors.
        self.seat_offset_mm = 0.0
        self.target_counts: int | None = None
        self.limit_hit = False

    @property
    def moving(self) -> bool:
        return self.target_counts is not None

    def position_mm(self, delta_e: DeltaE) -> float:
        """Continuous rack position relative to the last zeroing (before quantisation)."""
        return (self.tip_depth_mm - self.seat_offset_mm + delta_e(self.tip_depth_mm)
                - self._zero_mm)

    def counts(self, delta_e: DeltaE) -> int:
        """The encoder reading."""
        return round(self.position_mm(delta_e) / self._p.mm_per_count)

    def zero(self, delta_e: DeltaE) -> None:
        """Make the present position read 0 (quadrature counter cleared)."""
        self._zero_mm += self.counts(delta_e) * self._p.mm_per_count

    def start(self, target_counts: int) -> None:
        self.target_counts = target_counts
        self.limit_hit = False

    def stop(self) -> None:
        self.target_counts = None

    def remaining_s(self, delta_e: DeltaE) -> float:
        """Time to the target at rack speed (an estimate while the CDM moves too)."""
        if self.target_counts is None:
            return float("inf")
        err = self.target_counts * self._p.mm_per_count - self.position_mm(delta_e)
        return abs(err) / self._p.rack_speed_mm_s

    def step(self, dt_s: float, delta_e: DeltaE) -> None:
        """Drive toward the target for ``dt_s``; on arrival or at a channel end, stop."""
        if self.target_counts is None:
            return
        budget = self._p.rack_speed_mm_s * dt_s
        goal = self.target_counts * self._p.mm_per_count
        for _ in range(8):  # ΔE changes slowly with depth: a few fixed-point steps land it
            err = goal - self.position_mm(delta_e)
            if abs(err) <= 0.25 * self._p.mm_per_count:
                break
            move = max(-budget, min(budget, err))
            budget -= abs(move)
            self._set_depth(self.tip_depth_mm + move)
            if self.limit_hit or budget <= 1e-12:
                break
        if self.counts(delta_e) == self.target_counts or self.limit_hit:
            self.target_counts = None

    def set_by_hand(self, counts: int, delta_e: DeltaE) -> None:
        """Slide the rack by hand until the encoder reads ``counts`` (or the channel ends)."""
        self.target_counts = None
        self.limit_hit = False
        goal = counts * self._p.mm_per_count
        for _ in range(50):
            err = goal - self.position_mm(delta_e)
            if abs(err) <= 0.25 * self._p.mm_per_count or self.limit_hit:
                break
            self._set_depth(self.tip_depth_mm + err)

    def _set_depth(self, depth_mm: float) -> None:
        clipped = min(max(depth_mm, 0.0), self._p.cdm_length_mm)
        self.limit_hit = clipped != depth_mm
        self.tip_depth_mm = clipped
