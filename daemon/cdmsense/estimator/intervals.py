"""A model's calibrated joint intervals, as its sidecar carries them (``"intervals"``).

``make model`` (:mod:`cdmsense.training.intervals`) writes, for every shipped model, the radius
(mm) of a circle around each joint estimate that holds the true joint with probability 0.9 on
held-out trials (split-conformal, calibrated by trial)::

    "intervals": {"format": "cdmsense-intervals/1", "level": 0.9,
                  "radius_mm": [r1, r2, r3, r4, r5], ...}

``radius_mm[k]`` is joint k+1's (``null`` where the calibration had no rows of that joint). A
sidecar without the block, or with a malformed one, has no intervals: the model still runs and
its estimates carry no ``r90_mm`` (an old model stays usable; a broken block is logged, not
fatal, because the interval is an addition to the estimate, not the estimate).

A full-shape model may also carry a ``"partner"`` rule (:class:`PartnerRadii`): its radii then
follow each reading, scaled by how far another shipped model's estimate of the same joint is.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

INTERVALS_FORMAT = "cdmsense-intervals/1"
INTERVAL_LEVEL = 0.9
N_JOINTS = 5

JointRadii = tuple[float | None, ...]


def radii_of(sidecar: dict[str, Any], name: str = "model") -> JointRadii | None:
    """The per-joint 90 % radii (mm) of a sidecar, or None when it has no usable calibration."""
    block = sidecar.get("intervals")
    if block is None:
        return None
    try:
        if block.get("format") != INTERVALS_FORMAT or float(block["level"]) != INTERVAL_LEVEL:
            raise ValueError(f"format {block.get('format')!r}, level {block.get('level')!r}")
        raw = list(block["radius_mm"])
        if len(raw) != N_JOINTS:
            raise ValueError(f"{len(raw)} radii, not {N_JOINTS}")
        radii: list[float | None] = []
        for r in raw:
            if r is None:
                radii.append(None)
                continue
            value = float(r)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"radius {r!r} is not a finite distance")
            radii.append(value)
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        log.warning("model %s: its sidecar's intervals are not usable (%s); estimates carry no "
                    "interval", name, exc)
        return None
    if all(r is None for r in radii):
        return None
    return tuple(radii)


PARTNER_KIND = "partner-disagreement"


@dataclass(frozen=True, slots=True)
class PartnerRadii:
    """Radii that follow the trial: ``r_k = quantile_k · (floor_k + d_k)``, where ``d_k`` is how
    far (mm) joint k's estimate is from a *partner* model's estimate of the same joint on the
    same reading (two full-shape networks trained apart; where they disagree the reading is
    unlike their training, and the error is larger: ``training.partner_intervals``).

    The sidecar carries it beside the fixed radii, which stay the fallback when the partner
    is missing or is not the file that was calibrated against (its ``onnx_sha256``)::

        "intervals": {..., "radius_mm": [...],
                      "partner": {"kind": "partner-disagreement", "model": "depth",
                                  "onnx_sha256": "...", "quantile": [q1, ..., q5],
                                  "floor_mm": [f1, ..., f5]}}
    """

    model: str
    onnx_sha256: str
    quantile: tuple[float, ...]  # per joint
    floor_mm: tuple[float, ...]

    def radii(self, estimate: Any, partner: Any) -> JointRadii:
        """Per joint, the radius (mm) for ``estimate`` given ``partner``'s output, both the
        flat ``x1, y1, ..., x5, y5`` rows of full-shape models."""
        q = self.quantile
        out: list[float | None] = []
        for k in range(N_JOINTS):
            dx = float(estimate[2 * k]) - float(partner[2 * k])
            dy = float(estimate[2 * k + 1]) - float(partner[2 * k + 1])
            out.append(q[k] * (self.floor_mm[k] + math.hypot(dx, dy)))
        return tuple(out)


def partner_of(sidecar: dict[str, Any], name: str = "model") -> PartnerRadii | None:
    """The sidecar's partner rule, or None (none, or malformed: logged, fixed radii used)."""
    block = (sidecar.get("intervals") or {}).get("partner")
    if block is None:
        return None
    try:
        if block.get("kind") != PARTNER_KIND:
            raise ValueError(f"kind {block.get('kind')!r}")
        floor = tuple(float(f) for f in block["floor_mm"])
        q = tuple(float(v) for v in block["quantile"])
        if len(floor) != N_JOINTS or not all(math.isfinite(f) and f >= 0 for f in floor):
            raise ValueError(f"floor_mm {block['floor_mm']!r}")
        if len(q) != N_JOINTS or not all(math.isfinite(v) and v > 0 for v in q):
            raise ValueError(f"quantile {block['quantile']!r}")
        return PartnerRadii(str(block["model"]), str(block["onnx_sha256"]), q, floor)
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        log.warning("model %s: its sidecar's partner intervals are not usable (%s); its fixed "
                    "radii are used", name, exc)
        return None
