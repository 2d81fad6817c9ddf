"""The ``cdmsense`` command line. Every option also reads ``CDMSENSE_<NAME>``."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import sqlite3
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import click

from cdmsense import __version__
from cdmsense.cli_errors import Commands, describe_store_error
from cdmsense.scan_commands import scan_fusion
from cdmsense.vision.board_defaults import DEFAULT_PATTERN, DEFAULT_SQUARE_MM

if TYPE_CHECKING:
    from cdmsense.logsafety import SecretScrubber

log = logging.getLogger("cdmsense")

GroundTruth = Literal["world", "camera", "none"]


def _setup_logging(level: str) -> SecretScrubber:
    """One handler on the root logger (uvicorn's loggers propagate to it), with a filter that
    blanks the access token and any ``token=`` value in every line."""
    from cdmsense.logsafety import install

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)-7s %(name)s: %(message)s"))
    scrubber = install(handler)
    logging.basicConfig(level=level.upper(), handlers=[handler], force=True)
    return scrubber


def _stoppable() -> None:
    """Let SIGINT and SIGTERM stop this process: a blocked signal mask and an ignored signal
    are inherited across exec from whatever started it (a test runner's thread, a shell that
    ran it in the background), and then Ctrl-C or a SIGTERM would never reach the daemon or
    the twin."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _settings(**options: Any) -> Any:
    from pydantic import ValidationError

    from cdmsense.config import Settings

    try:
        return Settings(**{k: v for k, v in options.items() if v is not None})
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}" for err in exc.errors()
        )
        raise click.UsageError(f"invalid settings: {problems}") from None


def _nats_access_options(func: Any) -> Any:
    """The NATS server and how to log in to it (serve --nats, hub, pull): docs/fleet.md."""
    for option in reversed((
        click.option("--nats-user", help="NATS user (with --nats-password; env "
                     "CDMSENSE_NATS_USER)."),
        click.option("--nats-password", help="NATS password; prefer the environment, "
                     "CDMSENSE_NATS_PASSWORD, to the command line."),
        click.option("--nats-creds", type=click.Path(path_type=Path),
                     help="NATS credentials file (JWT and nkey seed)."),
        click.option("--nats-nkey", type=click.Path(path_type=Path),
                     help="NATS nkey seed file."),
        click.option("--nats-ca", type=click.Path(path_type=Path),
                     help="CA bundle that signed a tls:// server's certificate."),
        click.option("--nats-cert", type=click.Path(path_type=Path),
                     help="Client certificate for mutual TLS (with --nats-key)."),
        click.option("--nats-key", type=click.Path(path_type=Path),
                     help="Client key for mutual TLS."),
    )):
        func = option(func)
    return func


@click.group(cls=Commands,  # a file it cannot write is an error message, not a traceback
             context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="cdmsense")
def main() -> None:
    """CDMSense: shape sensing of a continuum manipulator with sliding resistive flex sensors.

    Start with `cdmsense serve` (the daemon on the digital twin) and open the printed URL.
    """


@main.command()
@click.option("--host", help="Address to bind [default: 127.0.0.1; env CDMSENSE_HOST].")
@click.option("--port", type=int, help="TCP port, 0 for any free one [default: 8000].")
@click.option("--rig", help="'sim' (digital twin behind a pty), a serial device path, a "
              "pyserial URL, or replay:FILE.mcap (play a recording back) [default: sim].")
@click.option("--camera", help="'sim' (the twin's camera), 'none', a device index, a URL, a "
              "video file, a folder of images or 'realsense' [default: none].")
@click.option("--model", type=click.Path(path_type=Path), help="ONNX model to load at start.")
@click.option("--data-dir", type=click.Path(path_type=Path),
              help="Database, token and exports [default: ~/.local/share/cdmsense].")
@click.option("--sample-rate", "sample_rate_hz", type=int, help="Rig sample rate, Hz [20].")
@click.option("--record", is_flag=True, default=None,
              help="Also record the whole run to <data-dir>/recordings/run-*.mcap (every "
              "trial is recorded to its own file anyway).")
@click.option("--record-camera-fps", type=float,
              help="Camera frames per second written to recordings, 0 for none [5].")
@click.option("--speed", "replay_speed", type=float,
              help="Playback speed with --rig replay:FILE.mcap (4 = four times real time) [1].")
@click.option("--foxglove-port", type=int,
              help="Start the Foxglove WebSocket server on this port (0: any free one); "
              "needs the 'foxglove' extra.")
@click.option("--foxglove-host", help="Address of the Foxglove server [127.0.0.1].")
@click.option("--foxglove-allow-remote", is_flag=True, default=None,
              help="Allow a non-loopback --foxglove-host; that server has no token check.")
@click.option("--nats", help="Join the lab: NATS server URL(s), nats:// or tls:// (needs the "
              "'fleet' extra and --rig-id); off when not given.")
@click.option("--rig-id", help="This rig's name in the lab: letters, digits, - and _.")
@_nats_access_options
@click.option("--nats-shape-hz", type=float,
              help="Shape frames per second sent to the lab on cdm.<rig>.shape, 0 for none [2].")
@click.option("--nats-heartbeat-s", type=float,
              help="Heartbeat and status period in the lab's rigs bucket, s [2].")
@click.option("--nats-rig-ttl-s", type=float,
              help="A silent rig leaves the rigs bucket after this, s (when this daemon "
              "creates the bucket) [15].")
@click.option("--shape-socket", type=click.Choice(["direct", "asgi"]),
              help="Who serves /ws/shape: the daemon's own WebSocket server ('direct': each "
              "frame written to every ready socket as it is published) or the ASGI route "
              "[direct].")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]))
def serve(**options: Any) -> None:
    """Run the daemon: rig link, camera, estimator, REST API, WebSockets and dashboard."""
    import uvicorn

    from cdmsense.api.app import create_app, shape_sockets
    from cdmsense.api.auth import TokenError, configured_token, dashboard_url
    from cdmsense.api.http_protocol import server_protocol, uvicorn_connection_limit
    from cdmsense.api.ws_protocol import FlowControlledWebSocketProtocol

    _stoppable()
    settings = _settings(**options)
    scrubber = _setup_logging(settings.log_level)
    from cdmsense.compose import CameraConfigError, build_services
    from cdmsense.fleet.connection import (
        FleetConfigError,
        access_from_settings,
        rig_id_from_settings,
    )
    from cdmsense.live.foxglove_bridge import FoxgloveConfigError
    from cdmsense.recording.replay import ReplayError
    from cdmsense.store.datadir import DataDirBusy, DataDirLock

    try:
        configured_token(settings)  # refuse a public bind without a token before any I/O
        if settings.nats:  # the lab's options are checked before anything starts, too
            access_from_settings(settings)
            rig_id_from_settings(settings)
        # The data directory's lock comes before anything else touches the directory (the
        # token file, the twin's link, the database): a second daemon stops here.
        lock = DataDirLock.acquire(settings.data_dir)
        app = create_app(settings, build_services(settings, lock))
    except (TokenError, CameraConfigError, DataDirBusy, ReplayError, FoxgloveConfigError,
            FleetConfigError) as exc:
        raise click.ClickException(str(exc)) from None
    except sqlite3.Error as exc:  # the store, on a full or read-only disk: not a traceback
        raise click.ClickException(describe_store_error(settings.data_dir, exc)) from None
    from cdmsense.api.state import api_state

    token = api_state(app).token
    scrubber.add_secret(token)
    if settings.nats_password is not None:
        scrubber.add_secret(settings.nats_password.get_secret_value())
    # /ws/shape is served by the daemon's own server, on the same port, unless told not to.
    takeover = shape_sockets(app).claim if settings.shape_socket == "direct" else None

    class AnnouncingServer(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started and self.servers:
                port = self.servers[0].sockets[0].getsockname()[1]
                click.echo(f"CDMSense {__version__} on rig {settings.rig}; dashboard:\n"
                           f"    {dashboard_url(settings, token, port)}", err=False)
                if settings.nats:
                    click.echo(f"    in the lab as rig {settings.rig_id} on "
                               f"{access_from_settings(settings).describe()}")
                sys.stdout.flush()

    # Built: what is alive now lives as long as the daemon; no full garbage collection (each
    # holds the GIL, so the loop) walks it again (loop_policy.py).
    from cdmsense.loop_policy import freeze_startup_heap

    freeze_startup_heap()
    # log_config=None: uvicorn's loggers propagate to the scrubbing handler above instead of
    # getting handlers of their own.
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_config=None,
                            log_level=settings.log_level, lifespan="on",
                            ws=FlowControlledWebSocketProtocol,  # uvicorn's sans-I/O one, held
                            access_log=False, server_header=False,
                            http=server_protocol(settings.header_timeout_s,
                                                 settings.body_timeout_s, takeover,
                                                 max_connections=settings.max_connections),
                            timeout_keep_alive=settings.idle_timeout_s,
                            limit_concurrency=uvicorn_connection_limit(
                                settings.max_connections))
    # uvicorn shuts down gracefully on SIGINT/SIGTERM, then re-raises the signal; by then every
    # task has been cancelled and awaited, so that re-raised signal means a clean exit (code 0).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _exit_cleanly)
    AnnouncingServer(config).run()
    log.info("daemon stopped")


def _exit_cleanly(signum: int, frame: object) -> None:
    raise SystemExit(0)


def _nats_settings(options: dict[str, Any]) -> tuple[Any, Any]:
    from cdmsense.fleet.connection import FleetConfigError, access_from_settings

    settings = _settings(**options)
    try:
        access = access_from_settings(settings)
    except FleetConfigError as exc:
        raise click.UsageError(str(exc)) from None
    try:
        import nats  # noqa: F401
    except ImportError:
        raise click.ClickException("this command needs the 'fleet' extra: pip install "
                                   "'cdmsense[fleet]'") from None
    return settings, access


@main.command()
@click.option("--nats", required=True, help="NATS server URL(s) of the lab, nats:// or tls://.")
@_nats_access_options
@click.option("--host", help="Address of the hub's page [127.0.0.1].")
@click.option("--port", type=int, default=8100, show_default=True,
              help="TCP port of the hub's page, 0 for any free one.")
@click.option("--data-dir", type=click.Path(path_type=Path),
              help="Where the hub keeps its access token [~/.local/share/cdmsense/hub].")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]))
def hub(**options: Any) -> None:
    """One page for the lab: every rig on the NATS server (live/dead, state, progress), start a
    campaign on any, e-stop any, list and download every archive. See docs/fleet.md."""
    import uvicorn

    from cdmsense.api.auth import TokenError, dashboard_url
    from cdmsense.config import REPO_ROOT, default_data_dir
    from cdmsense.hub.app import create_hub_app
    from cdmsense.hub.lab import Lab

    if options.get("data_dir") is None:
        options["data_dir"] = default_data_dir() / "hub"
    settings, access = _nats_settings(options)
    scrubber = _setup_logging(settings.log_level)
    try:
        app = create_hub_app(settings, Lab(access), REPO_ROOT / "web" / "hub")
    except TokenError as exc:
        raise click.ClickException(str(exc)) from None
    token: str = app.state.token
    scrubber.add_secret(token)

    class AnnouncingServer(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started and self.servers:
                port = self.servers[0].sockets[0].getsockname()[1]
                click.echo(f"CDMSense hub {__version__} on NATS {access.describe()}; page:\n"
                           f"    {dashboard_url(settings, token, port)}")
                sys.stdout.flush()

    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_config=None,
                            log_level=settings.log_level, lifespan="on", access_log=False,
                            server_header=False, timeout_keep_alive=settings.idle_timeout_s)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _exit_cleanly)
    AnnouncingServer(config).run()


@main.command()
@click.option("--nats", required=True, help="NATS server URL(s) of the lab.")
@_nats_access_options
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="Folder for the archives (OUT/<rig>/<name>.zip).")
@click.option("--rig", "rig_filter", help="Only this rig's archives.")
@click.option("--campaign", type=int, help="Only campaign ID (with --rig).")
@click.option("--trial", type=int, help="Only the stand-alone trial ID (with --rig).")
@click.option("--list", "list_only", is_flag=True, help="List what is there; fetch nothing.")
@click.option("--csv", "as_csv", is_flag=True,
              help="Also write every trial's full-layout CSV to OUT/csv/ for "
              "`cdmsense train --data OUT/csv`.")
def pull(nats: str, out: Path, rig_filter: str | None, campaign: int | None,
         trial: int | None, list_only: bool, as_csv: bool, **options: Any) -> None:
    """Fetch the lab's archives from the `trials` object store (checked by SHA-256; what is
    already there and the same is not fetched again)."""
    from cdmsense.hub.pull import PullError
    from cdmsense.hub.pull import pull as run_pull

    if campaign is not None and trial is not None:
        raise click.UsageError("give --campaign or --trial, not both")
    _setup_logging("warning")
    _, access = _nats_settings({"nats": nats, **options})
    kind = "campaign" if campaign is not None else "trial" if trial is not None else None
    try:
        pulled = asyncio.run(run_pull(access, out, rig=rig_filter, kind=kind,
                                      dataset_id=campaign if campaign is not None else trial,
                                      list_only=list_only, csv=as_csv,
                                      progress=lambda line: click.echo(line, err=True)))
    except PullError as exc:
        raise click.ClickException(str(exc)) from None
    for item in pulled:
        about = item.info
        what = (f"{about.rig} {about.kind} {about.dataset_id} {about.state}, {about.rows} rows"
                if about is not None else "not a CDMSense archive")
        click.echo(f"{item.name}\t{item.bytes} bytes\t{what}"
                   + ("" if list_only else f"\t{item.path}"))
    if not pulled:
        click.echo("no archive matches", err=True)
    else:
        fetched = sum(p.fetched for p in pulled)
        click.echo(f"{len(pulled)} archives, {fetched} fetched"
                   + (f"; CSVs in {out / 'csv'}" if as_csv else ""), err=True)


@main.command("nats-config")
@click.option("--rig", "rigs", multiple=True, help="A rig's user (its rig id); repeatable.")
@click.option("--operator", "operators", multiple=True, help="An operator's user (the hub).")
@click.option("--viewer", "viewers", multiple=True, help="A viewer's user.")
@click.option("--port", type=int, default=4222, show_default=True)
@click.option("--store-dir", default="/var/lib/nats", show_default=True,
              help="JetStream's store directory.")
def nats_config(rigs: tuple[str, ...], operators: tuple[str, ...], viewers: tuple[str, ...],
                port: int, store_dir: str) -> None:
    """Print a nats-server config for a lab: JetStream on, and one user per rig, operator
    and viewer with the permissions of docs/fleet.md (each with a new random password)."""
    import secrets

    from cdmsense.fleet.permissions import (
        LabUser,
        operator_permissions,
        rig_permissions,
        server_authorization,
        viewer_permissions,
    )
    from cdmsense.fleet.wire import WireError

    if not (rigs or operators or viewers):
        raise click.UsageError("name at least one user: --rig ID, --operator NAME, --viewer NAME")
    try:
        users = ([LabUser(r, secrets.token_urlsafe(18), rig_permissions(r)) for r in rigs]
                 + [LabUser(o, secrets.token_urlsafe(18), operator_permissions())
                    for o in operators]
                 + [LabUser(v, secrets.token_urlsafe(18), viewer_permissions())
                    for v in viewers])
    except WireError as exc:
        raise click.UsageError(str(exc)) from None
    click.echo(f"# nats-server -c this-file  (written by cdmsense {__version__}; docs/fleet.md)")
    click.echo(f"listen: 0.0.0.0:{port}")
    click.echo(f"jetstream {{ store_dir: {store_dir!r} }}")
    click.echo(server_authorization(users), nl=False)


@main.command("sim-rig")
@click.option("--link", type=click.Path(path_type=Path), required=True,
              help="Symlink to create, pointing at the twin's pseudo-terminal.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--time-scale", type=float, default=1.0, show_default=True,
              help="Run the twin this many times faster than real time.")
@click.option("--no-slide", is_flag=True, help="Racks moved by hand (no 'slide' capability).")
@click.option("--profile", type=click.Choice(["realistic", "clean", "paper"]),
              default="realistic", show_default=True,
              help="realistic: the calibrated twin (docs/simulator.md); clean: no imperfections "
              "but ADC noise; paper: the earlier paper-conditions preset.")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]),
              default="info", show_default=True)
def sim_rig(link: Path, seed: int, time_scale: float, no_slide: bool, profile: str,
            log_level: str) -> None:
    """The digital twin's firmware alone, on a pseudo-terminal reached through LINK."""
    from cdmsense.sim.service import run_sim_rig_forever

    _stoppable()
    _setup_logging(log_level)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(run_sim_rig_forever(link, seed=seed, time_scale=time_scale,
                                        slide=not no_slide, profile=profile))


@main.command("calibrate-camera")
@click.option("--images", type=click.Path(path_type=Path, exists=True, file_okay=False),
              required=True, help="Folder of checkerboard photos (jpg/png).")
@click.option("--pattern", default=DEFAULT_PATTERN, show_default=True,
              help="Inner corners of the board, COLSxROWS (as the dashboard's form).")
@click.option("--square-mm", type=float, default=DEFAULT_SQUARE_MM, show_default=True,
              help="Edge of one square, mm (as the dashboard's form; 1 gives results in "
                   "squares).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def calibrate_camera(images: Path, pattern: str, square_mm: float, as_json: bool) -> None:
    """Checkerboard calibration of a folder of images: RMS reprojection error (px), intrinsics."""
    from cdmsense.vision.calibrate_cli import calibrate_camera_command

    sys.exit(calibrate_camera_command(images, pattern, square_mm, as_json))


def _floats(text: str | None, n: int, what: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"{what}: {text!r} is not {n} comma-separated numbers") from None
    if len(values) != n:
        raise click.BadParameter(f"{what}: {text!r} is not {n} comma-separated numbers")
    return values


def _depths_option(text: str) -> str | list[float]:
    """``--depths``: sections, uniform or comma-separated depths (mm)."""
    value = text.strip().lower()
    if value in ("sections", "uniform"):
        return value
    try:
        return [float(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r} is not sections, uniform or comma-separated "
                                 "depths in mm", param_hint="--depths") from None


@main.command("sim-dataset")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Folder for the archive (zip), its CSVs and manifest.json.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="The campaign's seed: its trials' draws and noise (the rig stays the same).")
@click.option("--sections", default="1,2,3,4,5", show_default=True,
              help="Sections to visit, comma-separated (1..5).")
@click.option("--repeats", type=int, default=3, show_default=True, help="Passes over sections.")
@click.option("--direction", type=click.Choice(["positive", "negative", "both"]),
              default="both", show_default=True)
@click.option("--max-steps", type=int, default=1440, show_default=True, help="Peak, steps.")
@click.option("--increment", type=int, default=10, show_default=True, help="Step size, steps.")
@click.option("--settle-s", type=float, default=0.5, show_default=True,
              help="Settling after each move, s of twin time.")
@click.option("--samples-per-step", type=int, default=10, show_default=True)
@click.option("--frames-per-step", type=int, default=5, show_default=True)
@click.option("--pattern", type=click.Choice(["paper", "partial", "reversals", "holds", "mixed",
                                              "scan"]),
              default="paper", show_default=True,
              help="Tendon motion per trial: the paper's loop, partial cycles, reversals at "
              "random depths, holds; mixed: each repeat the next of the four; scan: the bend "
              "held at 4 levels while both racks sweep 1..86 mm and back (motorised racks).")
@click.option("--depths", default="sections", show_default=True,
              help="Where the sensors sit per trial: sections (each section's depth), uniform "
              "(each trial at a depth drawn uniformly over the body, 17.68..96.2 mm, seeded "
              "by --seed; one per section and repeat), or a comma-separated list of depths "
              "in mm (each repeat visits every one). Both paths; the racks SLIDE there.")
@click.option("--time-scale", type=float, default=100.0, show_default=True,
              help="Twin time per real second (the runner path).")
@click.option("--ground-truth", type=click.Choice(["camera", "world", "none"]),
              default="world", show_default=True,
              help="world: the twin's joints through the camera's error model (fast); camera: "
              "every frame rendered at 1080p and put through the vision pipeline (the runner "
              "path only; 45..150 ms a frame, so 0.3..0.8 s a row); none: no ground truth.")
@click.option("--noise", "--profile", "noise", type=click.Choice(["realistic", "clean", "paper"]),
              default="realistic", show_default=True,
              help="The twin's profile: realistic (calibrated, docs/simulator.md), clean (no "
              "imperfections but ADC noise: fast tests), paper (the earlier preset).")
@click.option("--rig-seed", type=int, help="Another rig (its sensor units, backlash, channels) "
              "for the realistic profile [default: the profile's rig, 1].")
@click.option("--direct", is_flag=True,
              help="Play the protocol on the twin's world directly (seconds, byte-for-byte "
              "repeatable) instead of through the trial runner and the firmware over the link.")
@click.option("--distal-gain", type=float,
              help="Out-of-family: another curvature distribution (tip notch bends 1 + this "
              "times the base notch; the profile's is 1.5).")
@click.option("--tip-load", help="Out-of-family: a force at the tip, FX,FY in N (tool frame).")
@click.option("--tip-load-sigma", type=float, help="Per-trial SD of the tip load, N.")
@click.option("--obstacle", help="Out-of-family: a rigid block beside the straight body, "
              "X0,X1,YWALL in mm, whose wall it may not cross (S-shapes).")
@click.option("--rfs-unit", help="A replaced flex sensor: FLAT[,BEND] factors on the rig's "
              "unit's flat resistance (ohm) and bend response (per rad), e.g. 1.25 for a unit "
              "25 % above it, 0.75,1.2 [default: the rig's own units, 1,1].")
@click.option("--rfs-unit-sensor", type=click.Choice(["L", "R", "both"]), default="both",
              show_default=True, help="Which sensor --rfs-unit replaces.")
def sim_dataset(out: Path, seed: int, sections: str, repeats: int, direction: str,
                max_steps: int, increment: int, settle_s: float, samples_per_step: int,
                frames_per_step: int, pattern: str, depths: str, time_scale: float,
                ground_truth: str,
                noise: str, rig_seed: int | None, direct: bool, distal_gain: float | None,
                tip_load: str | None, tip_load_sigma: float | None,
                obstacle: str | None, rfs_unit: str | None = None,
                rfs_unit_sensor: str = "both") -> None:
    """Run a whole campaign on the digital twin, faster than real time; write the archive.

    The default is the paper's dataset: 5 sections x 3 repeats, both directions, 578 rows per
    trial (15 trials), on the realistic twin. The same RigLink and trial runner as the daemon
    do the work (or, with --direct, the same protocol played on the twin's world).
    """
    from pydantic import ValidationError

    from cdmsense.sim.params import TwinParams
    from cdmsense.trials import CampaignSpec
    from cdmsense.trials.simdataset import sim_dataset as run_sim_dataset

    _setup_logging("warning")
    try:
        spec = CampaignSpec.model_validate({
            "sections": [int(x) for x in sections.split(",") if x.strip()],
            "repeats": repeats, "direction": direction, "max_steps": max_steps,
            "increment": increment, "settle_s": settle_s,
            "samples_per_step": samples_per_step, "frames_per_step": frames_per_step,
            "pattern": pattern, "pattern_seed": seed % 2**31,
            "depths": _depths_option(depths)})
    except (ValidationError, ValueError) as exc:
        raise click.UsageError(f"invalid campaign: {exc}") from None
    # The firmware's watchdog counts twin time. Sped up, 0.2 s of wall clock per twin-second
    # ended whole campaigns in a watchdog e-stop on a loaded machine (and always with camera
    # truth, whose 1080p frames stall the host longer), so the host gets the rig's 2 s of
    # wall clock; with camera truth 10 s (its renders and segmentation share the twin's
    # process and stall it longest). A trip holds the campaign, which a headless run has no
    # operator to resume: sim-dataset then says so and exits 1.
    wall_watchdog_s = 10.0 if ground_truth == "camera" else 2.0
    overrides: dict[str, Any] = {"watchdog_s": max(2.0, wall_watchdog_s * time_scale)}
    if rig_seed is not None:
        overrides["rig_seed"] = rig_seed
    if distal_gain is not None:
        overrides["distal_gain"] = distal_gain
    if (load := _floats(tip_load, 2, "--tip-load")) is not None:
        overrides["tip_load_n"] = load
    if tip_load_sigma is not None:
        overrides["tip_load_sigma_n"] = tip_load_sigma
    if (block := _floats(obstacle, 3, "--obstacle")) is not None:
        overrides["obstacle_mm"] = block
    if rfs_unit is not None:
        factors = _floats(rfs_unit, 2 if "," in rfs_unit else 1, "--rfs-unit")
        assert factors is not None
        overrides["rfs_unit_scale"] = factors if len(factors) == 2 else (factors[0], 1.0)
        overrides["rfs_unit_sensors"] = "LR" if rfs_unit_sensor == "both" else rfs_unit_sensor
    try:
        params = TwinParams.profile(noise, seed, **overrides)
    except (TypeError, ValueError) as exc:
        raise click.UsageError(f"invalid twin: {exc}") from None
    trial_specs = spec.trial_specs()
    total = sum(t.total_rows for t in trial_specs)
    started = time.monotonic()
    last_print = [0.0]

    def progress(event: dict[str, Any]) -> None:
        done = event.get("done_rows", event.get("done"))
        if isinstance(done, int):
            elapsed = time.monotonic() - started
            if done == total or elapsed - last_print[0] >= 2.0:
                last_print[0] = elapsed
                click.echo(f"  {done}/{total} rows ({100 * done / total:5.1f} %), "
                           f"{elapsed:6.1f} s elapsed", err=True)

    how = "directly on the world" if direct else f"through the runner, twin x{time_scale:g}"
    click.echo(f"sim-dataset: {len(trial_specs)} trials, {total} rows, seed {seed}, profile "
               f"{noise}, ground truth from {ground_truth}, {how}", err=True)
    if direct:
        if ground_truth != "world":
            raise click.UsageError("--direct records world truth only (the camera model)")
        from cdmsense.training.twin_data import generate_campaign

        out.mkdir(parents=True, exist_ok=True)
        archive = generate_campaign(out / f"cdmsense-dataset-seed{seed}.zip", campaign=spec,
                                    params=params, on_trial=lambda i, n: click.echo(
                                        f"  trial {i}/{n}, {time.monotonic() - started:6.1f} s "
                                        "elapsed", err=True))
        from cdmsense.trials.archive import extract_archive

        extract_archive(archive, out)
    else:
        try:
            archive = asyncio.run(run_sim_dataset(out, seed, spec, time_scale=time_scale,
                                                  ground_truth=cast(GroundTruth, ground_truth),
                                                  params=params, on_progress=progress))
        except RuntimeError as exc:
            raise click.ClickException(str(exc)) from None
    click.echo("", err=True)
    click.echo(f"wrote {archive} ({time.monotonic() - started:.1f} s)")


@main.command()
@click.option("--data", type=click.Path(path_type=Path, exists=True), required=True,
              help="A campaign archive (zip) or a folder of paper-layout CSVs.")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="Folder for the ONNX model, its sidecar, plots and report.")
@click.option("--variant", type=click.Choice(["paper", "fast", "full", "depth"]),
              default="paper", show_default=True,
              help="paper: the paper's net; fast: narrow; full: all joints; depth: all joints "
              "with the sensors' depth as an input (train it on --depths uniform data).")
@click.option("--width", type=int, help="Hidden width (paper 1024).")
@click.option("--epochs", type=int, help="At most this many epochs (early stopping).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--batch-size", type=int)
@click.option("--lr", type=float, help="Adam learning rate.")
@click.option("--patience", type=int, help="Early-stopping patience, epochs.")
@click.option("--threads", type=int, default=2, show_default=True, help="Torch CPU threads.")
@click.option("--name", help="Model name [default: the variant].")
@click.option("--int8", is_flag=True, help="Also quantise to int8.")
@click.option("--ablation", is_flag=True,
              help="Also train the same recipe on each input subset (encoders only, RFS only, "
              "RFS + mean position), for the evaluation's ablation table.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def train(data: Path, out: Path, variant: str, width: int | None, epochs: int | None, seed: int,
          batch_size: int | None, lr: float | None, patience: int | None, threads: int,
          name: str | None, int8: bool, ablation: bool, no_progress: bool) -> None:
    """Train the calibration network and export it to ONNX (needs the `train` extra)."""
    from cdmsense.training.train import train_command

    sys.exit(train_command(data, out, variant=variant, width=width, epochs=epochs, seed=seed,
                           batch_size=batch_size, lr=lr, patience=patience, threads=threads,
                           name=name, int8=int8, ablation=ablation, progress=not no_progress))


@main.command()
@click.option("--model", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              required=True, help="An ONNX model with its JSON sidecar beside it.")
@click.option("--csv", "csv_paths", required=True, multiple=True,
              help="A campaign archive or a folder of CSVs (paper layout accepted), optionally "
              "NAME=PATH to name the set; repeat for more sets (e.g. out-of-family campaigns), "
              "each reported on its own.")
@click.option("--fit", type=click.Path(path_type=Path, exists=True),
              help="Fit the baselines and the ablation on this dataset (every trial of it) "
              "instead of the model's own training trials.")
@click.option("--out", type=click.Path(path_type=Path, file_okay=False),
              help="Folder for report.md, report.json and the figures [default: a new folder "
              "under DATA_DIR/evaluations; never the model's folder].")
@click.option("--data-dir", type=click.Path(path_type=Path, file_okay=False),
              help="Data directory for the default --out [env CDMSENSE_DATA_DIR].")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option("--before", type=click.Path(path_type=Path, exists=True, dir_okay=False),
              help="The model an adapted --model came from (cdmsense adapt): both scored on "
              "the same trials, mean joint error (mm) before and after with 95 % intervals "
              "over trials and the fraction of the error recovered.")
def evaluate(model: Path, csv_paths: tuple[str, ...], fit: Path | None, out: Path | None,
             data_dir: Path | None, as_json: bool, before: Path | None = None) -> None:
    """Table I with 95 % intervals over trials, baselines and the ablation, for a model.

    Scores every trial of each dataset the model never trained or validated on; fits the
    baselines on the model's own training trials (or on --fit), never on the scored data.
    """
    import os

    from cdmsense.training.evaluate import evaluate_command

    if data_dir is None and os.environ.get("CDMSENSE_DATA_DIR"):
        data_dir = Path(os.environ["CDMSENSE_DATA_DIR"])
    sys.exit(evaluate_command(model, list(csv_paths), as_json, fit=fit, out=out,
                              data_dir=data_dir, before=before))


@main.command()
@click.option("--model", required=True,
              help="The trained model: an ONNX file with its sidecar, or the name of one in "
              "the data directory's models/ or the shipped models/ (e.g. fast).")
@click.option("--data", type=click.Path(path_type=Path, exists=True), required=True,
              help="ONE calibration trial with the camera's joints (ground truth) on the new "
              "sensor unit: a trial CSV (paper or full layout), or an archive/folder with "
              "--trial.")
@click.option("--trial", "trial_name", help="The trial of an archive or folder to calibrate on "
              "(its file stem, e.g. 05_s5_r1_trial5). A full loop at section 5, the deepest, "
              "calibrates best (docs/training.md, 'A new sensor unit').")
@click.option("--out", type=click.Path(path_type=Path, file_okay=False),
              help="Folder for the adapted model [default: DATA_DIR/models, where the daemon "
              "and the models panel find it; never the shipped models/].")
@click.option("--data-dir", type=click.Path(path_type=Path, file_okay=False),
              help="The daemon's data directory [env CDMSENSE_DATA_DIR; "
              "~/.local/share/cdmsense].")
@click.option("--name", help="Name of the adapted model [default: MODEL-adapted].")
@click.option("--space", type=click.Choice(["resistance", "adc"]), default="resistance",
              show_default=True, help="Where the affine map of R_L, R_R acts: on the sensor's "
              "resistance (the divider inverted: exact for a unit whose flat resistance and "
              "bend response differ) or on the ADC counts (approximate).")
@click.option("--replace", is_flag=True, help="Overwrite an adapted model of the same name.")
def adapt(model: str, data: Path, trial_name: str | None, out: Path | None,
          data_dir: Path | None, name: str | None, space: str, replace: bool) -> None:
    """Adapt a trained model to a new flex-sensor unit from one calibration trial.

    Fits four numbers, a scale and an offset of each sensor's reading (R_L, R_R in ADC
    counts, mapped as resistances), in front of the frozen network by least squares against
    the camera's joints (mm) of the trial (a second or two), and
    writes MODEL-adapted (.onnx + .json sidecar: the source model's digest, the trial's digest
    and the fitted map) into the data directory's models/. Needs ONNX Runtime, SciPy and the
    onnx package (the 'train' extra; torch is not used). Then compare before and after on
    the unit's other trials: cdmsense evaluate --model ADAPTED.onnx --before MODEL.onnx --csv
    DATA.
    """
    from cdmsense.config import default_data_dir
    from cdmsense.training.adapt import AdaptError, adapt_model, resolve_model

    settings = _settings(data_dir=data_dir)
    root = settings.data_dir or default_data_dir()
    shipped = [settings.models_dir]
    try:
        import onnx  # noqa: F401
    except ImportError:
        raise click.ClickException("adapt writes an ONNX graph and needs the onnx package: "
                                   "pip install 'cdmsense[train]'") from None
    try:
        path = resolve_model(model, [root / "models", *shipped])
        result = adapt_model(path, data, out if out is not None else root / "models",
                             shipped_dirs=shipped, name=name, trial_name=trial_name,
                             space=cast(Literal["resistance", "adc"], space), replace=replace,
                             progress=lambda line: click.echo(line, err=True))
    except AdaptError as exc:
        raise click.ClickException(str(exc)) from None
    click.echo(f"wrote {result.onnx_path}")


@main.command("export-rosbag")
@click.argument("target", metavar="TRIAL|campaign:ID")
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="The bag folder to create (for a campaign: a folder of one bag per trial).")
@click.option("--data-dir", type=click.Path(path_type=Path, file_okay=False),
              help="The daemon's data directory [default: ~/.local/share/cdmsense].")
def export_rosbag(target: str, out: Path, data_dir: Path | None) -> None:
    """A trial's (or a campaign's) recordings as ROS 2 bags: rosbag2, MCAP storage,
    standard messages (JointState, PoseArray, CompressedImage, String); needs the `ros` extra.

    TRIAL is a trial id (7 or trial:7); campaign:ID exports every trial of a campaign.
    """
    from cdmsense.config import default_data_dir
    from cdmsense.export.command import ExportError, export_rosbags, parse_target
    from cdmsense.export.rosbag import RosbagUnavailable

    settings = _settings(data_dir=data_dir)
    try:
        done = export_rosbags(settings.data_dir or default_data_dir(), parse_target(target), out,
                              default_mm_per_count=settings.mm_per_count)
    except (ExportError, RosbagUnavailable) as exc:
        raise click.ClickException(str(exc)) from None
    for trial_id, bag, counts in done:
        summary = ", ".join(f"{topic} {n}" for topic, n in counts.items())
        click.echo(f"trial {trial_id}: {bag} ({summary})")
    if not done:
        raise click.ClickException("no trial of that campaign has a recording")


main.add_command(scan_fusion)  # cdmsense scan-fusion fit / evaluate

if __name__ == "__main__":  # pragma: no cover
    main()
