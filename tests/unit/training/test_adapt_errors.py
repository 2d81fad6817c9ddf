"""``cdmsense adapt`` tells a trial without ground truth by the dataset error's type (issue 14:
errors classified by type, never by a substring of their message)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cdmsense.training.adapt import AdaptError, calibration_trial
from cdmsense.training.dataset import DatasetError, NoCompleteRow, load_dataset

HEADER = "E_L,E_R,R_L,R_R," + ",".join(f"x{n},y{n}" for n in range(1, 6))


def _camera_free_trial(path: Path) -> Path:
    """A paper-layout CSV of a trial run without the camera: its joint columns are empty."""
    lines = [HEADER] + [f"56.9,56.9,{500 + i},{510 - i}" + "," * 10 for i in range(5)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_trial_without_joints_is_a_no_complete_row_error(tmp_path: Path) -> None:
    with pytest.raises(NoCompleteRow) as caught:
        load_dataset(_camera_free_trial(tmp_path / "no-camera.csv"))
    assert isinstance(caught.value, DatasetError) and "no row with all" in str(caught.value)


def test_adapt_says_it_needs_the_camera_s_joints(tmp_path: Path) -> None:
    with pytest.raises(AdaptError, match="recorded with the camera"):
        calibration_trial(_camera_free_trial(tmp_path / "no-camera.csv"), None)


def test_another_dataset_error_reaches_adapt_as_it_is(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,dataset\n1,2,3\n")
    with pytest.raises(AdaptError) as caught:
        calibration_trial(bad, None)
    assert "recorded with the camera" not in str(caught.value)
