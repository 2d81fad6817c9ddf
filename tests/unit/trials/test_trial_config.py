"""The runner's configuration from the daemon's settings."""

from __future__ import annotations

from pathlib import Path

from cdmsense.config import Settings
from cdmsense.trials import RunnerConfig


def test_runner_config_reads_the_daemon_settings(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, mm_per_count=0.05, auto_resume=False)
    config = RunnerConfig.from_settings(settings, move_retries=5)
    assert config.mm_per_count == 0.05 and config.auto_resume is False
    assert config.section_depths_mm == tuple(settings.section_depths_mm)
    assert config.move_retries == 5
