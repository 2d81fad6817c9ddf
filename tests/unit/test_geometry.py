"""The rig's dimensions have one home (cdmsense.geometry): no other source file states them, and
the dashboard reads them from the daemon."""

from __future__ import annotations

import re
from pathlib import Path

import httpx
from pydantic import SecretStr

from cdmsense import geometry
from cdmsense.config import Settings
from support.twin import running_app

ROOT = Path(__file__).resolve().parents[2]
# The paper's numbers that are the rig's geometry, as a source file would write them.
NUMBERS = re.compile(r"(?<![\d.])(102\.14|95\.25|112\.24)(?![\d])")
# A dimension that is a common number elsewhere (7.5): caught where a source file sets it.
ASSIGNED = re.compile(r"(=|:)\s*(7\.5)(?![\d])")


def test_no_source_file_but_geometry_states_the_rigs_dimensions() -> None:
    found = []
    for folder, pattern in (("daemon", "*.py"), ("web", "*.js"), ("bench", "*.py")):
        for path in (ROOT / folder).rglob(pattern):
            if path == ROOT / "daemon" / "cdmsense" / "geometry.py":
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                code = line.split("#")[0]
                if NUMBERS.search(code) or ASSIGNED.search(code):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found, "the rig's dimensions stated outside cdmsense/geometry.py:\n" + "\n".join(
        found)


def test_the_section_depths_are_the_marker_notches_centres() -> None:
    pitch = geometry.CDM_LENGTH_MM / geometry.CDM_NOTCHES
    assert tuple(
        round((n - 0.5) * pitch, 3) for n in geometry.MARKER_NOTCHES) == geometry.SECTION_DEPTHS_MM
    assert Settings().section_depths_mm == geometry.SECTION_DEPTHS_MM
    assert geometry.CHANNEL_OFFSET_MM == 7.5  # midway through the wall: (9 + 6) / 2 mm


async def test_the_dashboard_gets_them_from_the_daemon(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, token=SecretStr("geometry-test-token-0123"),
                        rig="sim", camera="none", web_dir=tmp_path / "web")
    async with running_app(settings, connect=False) as daemon:
        answer = await daemon.client.get("/api/rig/geometry")
    assert answer.status_code == httpx.codes.OK
    body = answer.json()
    assert body["cdm_length_mm"] == geometry.CDM_LENGTH_MM
    assert body["cdm_outer_diameter_mm"] == geometry.CDM_OUTER_DIAMETER_MM
    assert body["max_steps"] == geometry.MAX_STEPS
    assert tuple(body["section_depths_mm"]) == geometry.SECTION_DEPTHS_MM
