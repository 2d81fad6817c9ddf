"""The ``cdmsense`` command line. Every option also reads ``CDMSENSE_<NAME>``."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import sys
from pathlib import Path
from typing import Any

import click

from cdmsense import __version__

log = logging.getLogger("cdmsense")


def _setup_logging(level: str) -> None:
    logging.basicConfig(
        level=level.upper(),
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        stream=sys.stderr,
    )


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


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="cdmsense")
def main() -> None:
    """CDMSense: shape sensing of a continuum manipulator with sliding resistive flex sensors.

    Start with `cdmsense serve` (the daemon on the digital twin) and open the printed URL.
    """


@main.command()
@click.option("--host", help="Address to bind [default: 127.0.0.1; env CDMSENSE_HOST].")
@click.option("--port", type=int, help="TCP port, 0 for any free one [default: 8000].")
@click.option("--rig", help="'sim' (digital twin behind a pty), a serial device path or a "
              "pyserial URL [default: sim].")
@click.option("--camera", help="'sim', 'none', a device index or a URL [default: none].")
@click.option("--model", type=click.Path(path_type=Path), help="ONNX model to load at start.")
@click.option("--data-dir", type=click.Path(path_type=Path),
              help="Database, token and exports [default: ~/.local/share/cdmsense].")
@click.option("--sample-rate", "sample_rate_hz", type=int, help="Rig sample rate, Hz [20].")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]))
def serve(**options: Any) -> None:
    """Run the daemon: rig link, camera, estimator, REST API, WebSockets and dashboard."""
    import uvicorn

    from cdmsense.api.app import create_app
    from cdmsense.api.auth import TokenError, dashboard_url, load_or_create_token

    settings = _settings(**options)
    _setup_logging(settings.log_level)
    from cdmsense.compose import build_services

    try:
        load_or_create_token(settings)  # refuse a public bind without a token before any I/O
        app = create_app(settings, build_services(settings))
    except TokenError as exc:
        raise click.ClickException(str(exc)) from None
    token: str = app.state.token

    class AnnouncingServer(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started and self.servers:
                port = self.servers[0].sockets[0].getsockname()[1]
                click.echo(f"CDMSense {__version__} on rig {settings.rig}; dashboard:\n"
                           f"    {dashboard_url(settings, token, port)}", err=False)
                sys.stdout.flush()

    config = uvicorn.Config(app, host=settings.host, port=settings.port,
                            log_level=settings.log_level, lifespan="on", ws="websockets-sansio",
                            access_log=False, server_header=False)
    # uvicorn shuts down gracefully on SIGINT/SIGTERM, then re-raises the signal; by then every
    # task has been cancelled and awaited, so that re-raised signal means a clean exit (code 0).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _exit_cleanly)
    AnnouncingServer(config).run()
    log.info("daemon stopped")


def _exit_cleanly(signum: int, frame: object) -> None:
    raise SystemExit(0)


@main.command("sim-rig")
@click.option("--link", type=click.Path(path_type=Path), required=True,
              help="Symlink to create, pointing at the twin's pseudo-terminal.")
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--time-scale", type=float, default=1.0, show_default=True,
              help="Run the twin this many times faster than real time.")
@click.option("--no-slide", is_flag=True, help="Racks moved by hand (no 'slide' capability).")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]),
              default="info", show_default=True)
def sim_rig(link: Path, seed: int, time_scale: float, no_slide: bool, log_level: str) -> None:
    """The digital twin's firmware alone, on a pseudo-terminal reached through LINK."""
    from cdmsense.sim.service import run_sim_rig_forever

    _setup_logging(log_level)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(run_sim_rig_forever(link, seed=seed, time_scale=time_scale,
                                        slide=not no_slide))


@main.command("calibrate-camera")
@click.option("--images", type=click.Path(path_type=Path, exists=True, file_okay=False),
              required=True, help="Folder of checkerboard photos (jpg/png).")
@click.option("--pattern", default="9x6", show_default=True,
              help="Inner corners of the board, COLSxROWS.")
@click.option("--square-mm", type=float, default=1.0, show_default=True,
              help="Edge of one square, mm (1 gives results in squares).")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def calibrate_camera(images: Path, pattern: str, square_mm: float, as_json: bool) -> None:
    """Checkerboard calibration of a folder of images: RMS reprojection error (px), intrinsics."""
    from cdmsense.vision.calibrate_cli import calibrate_camera_command

    sys.exit(calibrate_camera_command(images, pattern, square_mm, as_json))


if __name__ == "__main__":  # pragma: no cover
    main()
