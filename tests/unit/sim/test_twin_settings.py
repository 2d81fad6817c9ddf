"""The twin's obstacle and watchdog from the daemon's settings (issue 15: an S-shape scan on
`cdmsense serve`, CDMSENSE_SIM_OBSTACLE_MM), and bad values refused before anything starts."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from cdmsense.config import Settings


def test_the_obstacle_and_the_watchdog_come_from_the_environment(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CDMSENSE_SIM_OBSTACLE_MM", "[30, 75, 9.3]")
    monkeypatch.setenv("CDMSENSE_SIM_WATCHDOG_S", "60")
    settings = Settings()
    assert settings.sim_obstacle_mm == (30.0, 75.0, 9.3)
    assert settings.sim_watchdog_s == 60.0
    assert Settings(sim_obstacle_mm=None).sim_obstacle_mm is None  # the default: none


@pytest.mark.parametrize("bad", [(75.0, 30.0, 9.3), (30.0, 75.0, 0.0), (30.0, 30.0, 5.0)])
def test_a_block_that_is_no_block_is_refused(bad: tuple[float, float, float]) -> None:
    with pytest.raises(ValidationError, match="sim_obstacle_mm"):
        Settings(sim_obstacle_mm=bad)
    with pytest.raises(ValidationError):
        Settings(sim_watchdog_s=0)
