"""Entry points that start a twin behind a pseudo-terminal: for the CLI and the daemon.

``cdmsense sim-rig --link PATH`` calls :func:`run_sim_rig_forever` (or :func:`run_sim_rig` with
full parameters); ``cdmsense serve --rig sim`` calls :func:`sim_rig_behind_pty` to get the link
path to open and a coroutine function to run under its supervisor.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path

from cdmsense.clock import Clock, MonotonicClock
from cdmsense.sim.driver import FirmwareDriver
from cdmsense.sim.firmware import ReplugKind, TwinFirmware
from cdmsense.sim.params import TwinParams
from cdmsense.sim.pty import PtyTwin
from cdmsense.sim.world import TwinWorld


def _print(text: str) -> None:
    print(text, file=sys.stdout, flush=True)


def build_pty_twin(
    link: Path | None,
    params: TwinParams,
    clock: Clock,
    *,
    reset_on_replug: bool = True,
    replug: ReplugKind = "power",
    announce: Callable[[str], None] | None = None,
) -> PtyTwin:
    """World, firmware and driver on ``clock``, behind a :class:`PtyTwin` (pty not yet open).

    A twin with external loads (``--obstacle``, a tip load) steps in a worker thread: its load
    solve must not hold the event loop it shares with the daemon (``FirmwareDriver``)."""
    world = TwinWorld(params, clock)
    firmware = TwinFirmware(world, clock, params)
    driver = FirmwareDriver(firmware, clock, step_in_thread=params.has_loads)
    on_new = None
    if announce is not None:
        say = announce

        def on_new(path: str) -> None:
            say(f"sim-rig: twin firmware on {path}"
                + (f" (link {link} -> {path})" if link is not None else ""))

    return PtyTwin(driver, link, reset_on_replug=reset_on_replug, replug=replug,
                   on_new_pty=on_new)


async def run_sim_rig(
    link: Path,
    params: TwinParams,
    *,
    time_scale: float = 1.0,
    clock: Clock | None = None,
    announce: Callable[[str], None] = _print,
) -> None:
    """Run the twin firmware on a pty with ``link`` pointing at it, until cancelled.

    Prints the pty path (and again whenever it is re-created); on cancellation the pty is closed
    and the link removed. ``clock`` overrides ``time_scale``.
    """
    twin = build_pty_twin(link, params, clock or MonotonicClock(scale=time_scale),
                          announce=announce)
    await twin.run()


async def run_sim_rig_forever(
    link: Path, *, seed: int = 0, time_scale: float = 1.0, slide: bool = True,
    profile: str = "realistic",
) -> None:
    """:func:`run_sim_rig` with a profile's parameters (``realistic``, the default, ``clean`` or
    ``paper``; :meth:`TwinParams.profile`) and the given seed and slide capability."""
    params = TwinParams.profile(profile, seed, slide=slide)
    await run_sim_rig(link, params, time_scale=time_scale)


def sim_rig_behind_pty(
    link: Path,
    *,
    seed: int = 0,
    time_scale: float = 1.0,
    params: TwinParams | None = None,
) -> tuple[Path, Callable[[], Awaitable[None]]]:
    """Create the twin's pty and ``link`` now; return the link and the coroutine that serves it.

    The pty exists as soon as this returns, so the daemon can open ``link`` at once; the twin
    answers once the returned coroutine function runs (under the caller's supervisor). It stops
    on cancellation, closing the pty and removing the link.
    """
    base = params if params is not None else TwinParams()
    twin = build_pty_twin(link, dataclasses.replace(base, seed=seed),
                          MonotonicClock(scale=time_scale))
    twin.open()
    return link, twin.run
