"""Settings of the marker detector; they come from outside (config files, the API), so pydantic."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class HsvRange(BaseModel):
    """An OpenCV HSV box: hue 0..179 (degrees / 2), saturation and value 0..255.

    ``hue_min > hue_max`` means the range wraps through 0, as red does (e.g. 170..10).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    hue_min: int = Field(ge=0, le=179)
    hue_max: int = Field(ge=0, le=179)
    saturation_min: int = Field(ge=0, le=255)
    saturation_max: int = Field(default=255, ge=0, le=255)
    value_min: int = Field(ge=0, le=255)
    value_max: int = Field(default=255, ge=0, le=255)

    @model_validator(mode="after")
    def _ordered(self) -> HsvRange:
        if self.saturation_min > self.saturation_max or self.value_min > self.value_max:
            raise ValueError("saturation and value ranges need min <= max")
        return self

    @property
    def wraps(self) -> bool:
        return self.hue_min > self.hue_max


def _red() -> HsvRange:
    return HsvRange(hue_min=170, hue_max=10, saturation_min=90, value_min=60)


def _blue() -> HsvRange:
    return HsvRange(hue_min=95, hue_max=130, saturation_min=90, value_min=50)


class MarkerDetectionConfig(BaseModel):
    """How red joint markers and the blue base pair are found in a BGR frame."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    red: HsvRange = Field(default_factory=_red)
    blue: HsvRange = Field(default_factory=_blue)
    expected_joints: int = Field(default=5, ge=1)
    min_area_px: float = Field(default=120.0, gt=0, description="smallest marker blob, full res")
    max_area_px: float = Field(default=8000.0, gt=0, description="largest marker blob, full res")
    min_circularity: float = Field(
        default=0.6, ge=0, le=1, description="4*pi*area/perimeter^2 of an accepted blob"
    )
    open_kernel_px: int = Field(
        default=3, ge=0, description="side of the morphological opening; 0 turns it off"
    )
    downscale: int = Field(
        default=4, ge=1, le=8, description="coarse search on a frame this many times smaller"
    )
    roi_margin_px: int = Field(default=8, ge=2, description="full-res margin around a coarse hit")
    centroid: Literal["weighted", "contour"] = Field(
        default="weighted",
        description="'contour': moments of the blob's contour polygon; 'weighted': moments of"
        " the saturation inside the dilated contour (partial edge pixels count partly)",
    )
    weight_saturation_min: int = Field(default=20, ge=0, le=254)
    weight_saturation_max: int = Field(default=200, ge=1, le=255)
    weight_dilate_px: int = Field(default=2, ge=0, le=8)
    weight_hue_margin: int = Field(
        default=12, ge=0, le=60, description="hue units beyond the colour's range still weighted"
    )
    min_joint_spacing_mm: float = Field(default=8.0, ge=0)
    max_joint_spacing_mm: float = Field(default=32.0, gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> MarkerDetectionConfig:
        if self.min_area_px >= self.max_area_px:
            raise ValueError("min_area_px must be below max_area_px")
        if self.weight_saturation_min >= self.weight_saturation_max:
            raise ValueError("weight_saturation_min must be below weight_saturation_max")
        if self.min_joint_spacing_mm >= self.max_joint_spacing_mm:
            raise ValueError("min_joint_spacing_mm must be below max_joint_spacing_mm")
        return self
