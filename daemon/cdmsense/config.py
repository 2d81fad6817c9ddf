"""Daemon settings: every option reads ``CDMSENSE_<NAME>`` from the environment too."""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from cdmsense.geometry import SECTION_DEPTHS_MM

REPO_ROOT = Path(__file__).resolve().parents[2]

# The RFS tip depth for sections 1..5 (mm), where the red markers of joints 1..5 sit on the
# paper's CDM. A real rig sets its own.
DEFAULT_SECTION_DEPTHS_MM = SECTION_DEPTHS_MM


REPLAY_PREFIX = "replay:"


def default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "cdmsense"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Configuration of ``cdmsense serve``; command-line options override the environment."""

    model_config = SettingsConfigDict(env_prefix="CDMSENSE_", extra="forbid")

    host: str = Field("127.0.0.1", description="address to bind; loopback unless told otherwise")
    port: Annotated[int, Field(ge=0, le=65535)] = 8000
    rig: str = Field("sim", description="'sim' (the twin behind a pty), a device path or a URL")
    camera: str = Field("none", description="'sim', 'none', a device index or a URL")
    model: Path | None = Field(None, description="ONNX model to load at start")
    data_dir: Path = Field(default_factory=default_data_dir)
    web_dir: Path = REPO_ROOT / "web"
    models_dir: Path = REPO_ROOT / "models"
    token: SecretStr | None = Field(None, description="access token; generated when unset")
    allowed_hosts: list[str] = Field(default_factory=list, description="extra Host names")
    allowed_origins: list[str] = Field(default_factory=list, description="extra WS Origins")
    baudrate: int = 115200
    sample_rate_hz: Annotated[int, Field(ge=1, le=500)] = 20
    mm_per_count: Annotated[float, Field(gt=0)] = 0.02
    signal_history_samples: Annotated[int, Field(ge=1000, le=5_000_000)] = Field(
        320_000, description="live samples the daemon keeps for the dashboard's signals; "
                             "the newest 95 % are served (320000: 10 min at 500 Hz, 25 min at "
                             "200 Hz; 32 bytes each)")
    section_depths_mm: tuple[float, float, float, float, float] = DEFAULT_SECTION_DEPTHS_MM
    slide_tolerance_mm: Annotated[float, Field(gt=0)] = 0.5
    auto_resume: bool = True
    sim_seed: int = 0
    sim_profile: Literal["realistic", "clean", "paper"] = Field(
        "realistic", description="the twin's profile for --rig sim (TwinParams.profile)")
    sim_time_scale: Annotated[float, Field(gt=0, le=1000)] = 1.0
    sim_obstacle_mm: tuple[float, float, float] | None = Field(
        None, description="the twin only: a rigid block beside the straight body, (x0, x1, "
        "y_wall) mm in the tool frame, that the body may not cross: bent into it, the CDM "
        "takes an S-shape (as sim-dataset --obstacle); env CDMSENSE_SIM_OBSTACLE_MM="
        "'[30, 75, 9.3]'")
    sim_watchdog_s: Annotated[float | None, Field(gt=0, le=3600)] = Field(
        None, description="the twin only: its firmware's watchdog, s of twin time [the "
        "profile's, 2 s]; an obstacle's contact solve can hold the twin for a second or more "
        "per move on a loaded machine")
    log_level: str = "info"
    max_body_bytes: Annotated[int, Field(gt=0)] = 16 * 1024 * 1024
    max_model_upload_bytes: Annotated[int, Field(gt=0)] = Field(
        80 * 1024 * 1024, description="a model upload's whole body (POST /api/models): the "
        "ONNX file (at most 64 MiB; the paper's network is 16.8 MB), its sidecar and figures")
    estimate_stale_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        2.0, description="a joint estimate older than this (s) leaves the drawn shape")
    model_budget_us: Annotated[float, Field(gt=0, le=1e7)] = Field(
        1000.0, description="latency budget per estimate (µs); the dashboard warns above it")
    record: bool = Field(False, description="record the whole run to MCAP (trials always are)")
    record_camera_fps: Annotated[float, Field(ge=0, le=60)] = Field(
        5.0, description="camera frames per second written to recordings (0: none)")
    replay_speed: Annotated[float, Field(gt=0, le=100)] = Field(
        1.0, description="playback speed of a --rig replay:FILE recording")
    foxglove_port: Annotated[int | None, Field(ge=0, le=65535)] = Field(
        None, description="start the Foxglove WebSocket server on this port")
    foxglove_host: str = Field("127.0.0.1", description="address of the Foxglove server")
    foxglove_allow_remote: bool = Field(
        False, description="let the Foxglove server bind a non-loopback address (no token)")
    header_timeout_s: Annotated[float, Field(gt=0, le=300)] = Field(
        10.0, description="a request's line and headers must arrive within this, s")
    body_timeout_s: Annotated[float, Field(gt=0, le=3600)] = Field(
        60.0, description="a request's body must arrive within this after its headers, s")
    idle_timeout_s: Annotated[int, Field(ge=1, le=300)] = Field(
        5, description="an idle keep-alive connection is closed after this, s")
    shape_socket: Literal["direct", "asgi"] = Field(
        "direct", description="who serves /ws/shape: 'direct', the daemon's own WebSocket "
        "server (frames written to each socket as they are published), or 'asgi', the ASGI "
        "route (slower with many clients; for a server other than `cdmsense serve`)")
    max_connections: Annotated[int, Field(ge=8, le=100_000)] = Field(
        512, description="connections (and requests) at once; beyond it new requests get 503")

    # --- the lab: NATS JetStream (docs/fleet.md; the `fleet` extra). Off unless `nats` is set.
    nats: str | None = Field(None, description="NATS server URL(s), comma-separated "
                             "(nats://host:4222, tls://host:4222); unset: no NATS at all")
    rig_id: str | None = Field(None, description="this rig's name in the lab (subjects, the "
                               "`rigs` bucket, archive names); letters, digits, - and _")
    nats_user: str | None = Field(None, description="NATS user (with nats_password)")
    nats_password: SecretStr | None = Field(None, description="NATS password")
    nats_creds: Path | None = Field(None, description="NATS credentials file (JWT and nkey)")
    nats_nkey: Path | None = Field(None, description="NATS nkey seed file")
    nats_ca: Path | None = Field(None, description="CA bundle to verify a tls:// server")
    nats_cert: Path | None = Field(None, description="client certificate for mutual TLS")
    nats_key: Path | None = Field(None, description="client key for mutual TLS")
    nats_shape_hz: Annotated[float, Field(ge=0, le=50)] = Field(
        2.0, description="shape frames per second published on cdm.<rig>.shape (0: none)")
    nats_heartbeat_s: Annotated[float, Field(ge=0.2, le=60)] = Field(
        2.0, description="period of the heartbeat and status in the `rigs` bucket, s")
    nats_rig_ttl_s: Annotated[float, Field(ge=1, le=3600)] = Field(
        15.0, description="a rig silent this long leaves the `rigs` bucket, s (set when "
        "the bucket is created)")

    @field_validator("log_level")
    @classmethod
    def _level(cls, value: str) -> str:
        if value.lower() not in ("critical", "error", "warning", "info", "debug"):
            raise ValueError("log_level must be one of critical, error, warning, info, debug")
        return value.lower()

    @field_validator("sim_obstacle_mm")
    @classmethod
    def _obstacle(cls, value: tuple[float, float, float] | None
                  ) -> tuple[float, float, float] | None:
        if value is not None and (not value[0] < value[1] or value[2] == 0):
            raise ValueError("sim_obstacle_mm is (x0, x1, y_wall) mm with x0 < x1 and a wall "
                             "off the axis (y_wall != 0)")
        return value

    @property
    def loopback_only(self) -> bool:
        return is_loopback(self.host)

    @property
    def recordings_dir(self) -> Path:
        return self.data_dir / "recordings"

    @property
    def replay_file(self) -> Path | None:
        """The recording named by ``--rig replay:FILE``, or ``None`` for a live rig."""
        if self.rig.startswith(REPLAY_PREFIX):
            return Path(self.rig[len(REPLAY_PREFIX):]).expanduser()
        return None

    @property
    def db_path(self) -> Path:
        return self.data_dir / "cdmsense.sqlite3"
