"""Checkerboard calibration: real OpenCV sample photos and rendered views with known intrinsics."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cdmsense.sim.camera_render import CameraRenderer
from cdmsense.vision.calibrate_cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, calibrate_camera_command
from cdmsense.vision.calibration import (
    CalibrationError,
    CameraCalibration,
    calibrate_images,
    load_images,
    parse_pattern,
)

SAMPLES = Path(__file__).resolve().parents[2] / "data" / "checkerboard-opencv"


@pytest.fixture(scope="module")
def opencv_samples() -> CameraCalibration:
    return calibrate_images(load_images(SAMPLES), (9, 6), 1.0)


@pytest.fixture(scope="module")
def rendered_views(renderer: CameraRenderer) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(7)
    views = []
    for i in range(8):
        rvec, tvec = renderer.random_board_pose(rng, (9, 6), 12.0)
        views.append((f"view{i}.png", renderer.render_checkerboard((9, 6), 12.0, rvec, tvec).image))
    return views


def test_sample_photos_are_the_ones_listed() -> None:
    lines = (SAMPLES / "SHA256SUMS").read_text().splitlines()
    assert len(lines) == 13
    for line in lines:
        digest, name = line.split()
        assert hashlib.sha256((SAMPLES / name).read_bytes()).hexdigest() == digest


def test_real_photos_calibrate_well_under_half_a_pixel(opencv_samples: CameraCalibration) -> None:
    assert opencv_samples.n_views == 13 and opencv_samples.rejected == ()
    assert opencv_samples.image_size == (640, 480)
    assert opencv_samples.rms_px < 0.3  # OpenCV's own sample program reports about 0.4
    # The published result for these photos: f about 535 px, centre near the image centre.
    assert 520 < opencv_samples.fx_px < 550 and 520 < opencv_samples.fy_px < 550
    assert 300 < opencv_samples.cx_px < 380 and 200 < opencv_samples.cy_px < 280


def test_rendered_boards_recover_the_renderers_intrinsics(
    renderer: CameraRenderer, rendered_views: list[tuple[str, np.ndarray]]
) -> None:
    result = calibrate_images(rendered_views, (9, 6), 12.0)
    lens = renderer.lens
    assert result.n_views == len(rendered_views)
    for got, want in (
        (result.fx_px, lens.fx_px),
        (result.fy_px, lens.fy_px),
        (result.cx_px, lens.cx_px),
        (result.cy_px, lens.cy_px),
    ):
        assert abs(got - want) / want < 0.01
    assert result.rms_px < 0.1


def test_scale_comes_from_a_board_on_the_cdm_plane(renderer: CameraRenderer) -> None:
    views = []
    rng = np.random.default_rng(2)
    for i in range(4):
        rvec, tvec = renderer.random_board_pose(rng, (9, 6), 10.0)
        views.append((f"tilted{i}.png", renderer.render_checkerboard((9, 6), 10.0, rvec, tvec)))
    # Flat on the CDM plane, 150 mm below the camera, facing it squarely.
    flat_rvec = np.array([0.0, 0.0, 0.05])
    flat_tvec = np.array([-40.0, -25.0, renderer.height_mm])
    views.append(("flat.png", renderer.render_checkerboard((9, 6), 10.0, flat_rvec, flat_tvec)))
    result = calibrate_images([(n, b.image) for n, b in views], (9, 6), 10.0)
    assert result.px_per_mm_view == "flat.png"
    assert abs(result.px_per_mm - renderer.px_per_mm) / renderer.px_per_mm < 0.005


def test_result_round_trips_through_json(opencv_samples: CameraCalibration) -> None:
    again = CameraCalibration.from_dict(json.loads(opencv_samples.to_json()))
    assert np.array_equal(again.camera_matrix, opencv_samples.camera_matrix)
    assert np.array_equal(again.dist_coeffs, opencv_samples.dist_coeffs)
    assert again.to_dict() == opencv_samples.to_dict()
    model = again.camera_model()
    assert model.px_per_mm == opencv_samples.px_per_mm


def test_pattern_parsing() -> None:
    assert parse_pattern("9x6") == (9, 6)
    assert parse_pattern("7X5") == (7, 5)
    for bad in ("9", "9x", "axb", "1x6", "9x6x2"):
        with pytest.raises(CalibrationError):
            parse_pattern(bad)


def test_command_prints_a_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert calibrate_camera_command(SAMPLES, "9x6", 1.0, as_json=False) == EXIT_OK
    out = capsys.readouterr().out
    assert "RMS reprojection error" in out and "fx =" in out and "k1=" in out
    assert "13 of 13" in out


def test_command_prints_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert calibrate_camera_command(SAMPLES, "9x6", 1.0, as_json=True) == EXIT_OK
    data = json.loads(capsys.readouterr().out)
    assert data["n_views"] == 13 and data["image_size"] == [640, 480]
    assert data["rms_px"] < 0.3
    assert {"camera_matrix", "dist_coeffs", "px_per_mm", "timestamp"} <= data.keys()


def test_command_explains_an_empty_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert calibrate_camera_command(tmp_path, "9x6", 1.0, as_json=False) == EXIT_USAGE
    assert "no images" in capsys.readouterr().err
    assert calibrate_camera_command(tmp_path / "missing", "9x6", 1.0, as_json=True) == EXIT_USAGE
    captured = capsys.readouterr()
    assert "is not a folder" in json.loads(captured.out)["error"]


def test_command_explains_images_without_a_board(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"blank{i}.png"), np.full((480, 640, 3), 128, np.uint8))
    assert calibrate_camera_command(tmp_path, "9x6", 1.0, as_json=False) == EXIT_FAILED
    assert "found in 0 of 3 images" in capsys.readouterr().err


def test_command_rejects_a_bad_pattern_or_square(capsys: pytest.CaptureFixture[str]) -> None:
    assert calibrate_camera_command(SAMPLES, "nine-by-six", 1.0, as_json=False) == EXIT_USAGE
    assert calibrate_camera_command(SAMPLES, "9x6", 0.0, as_json=False) == EXIT_USAGE
    assert "positive" in capsys.readouterr().err
