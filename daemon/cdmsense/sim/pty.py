"""The twin behind a real pseudo-terminal, so the daemon reaches it like a USB serial port.

The pty's slave side is in raw mode (no echo, no line editing, 8-bit clean); the twin keeps its
own slave descriptor open so the master never sees EIO when the daemon closes its side, and
writes to a non-blocking master: when nobody reads the slave and its buffer fills, output is
dropped, as a UART with no reader would drop it. An optional symlink (``link``) always points at
the current pty and is re-pointed atomically (symlink to a temporary name, then ``os.replace``).

:meth:`PtyTwin.unplug` closes the pty like a pulled cable: the daemon's open descriptor hangs up
and the symlink disappears; :meth:`PtyTwin.replug` makes a new pty and re-points the symlink, and
reboots the firmware (``reset_on_replug``, as a real Arduino does): by default as a USB-powered
board does, from power-on (``replug="power"``: its counts restart at 0 while the tendons stay
pulled, ``EVT RESET,POR``); ``replug="dtr"`` is a board with its own supply, reset only by the host
opening its port again (``EVT RESET,EXT_KEPT``, counts kept). All I/O is non-blocking and driven by
``loop.add_reader``; :meth:`PtyTwin.run` cleans everything up when cancelled.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tty
from collections.abc import Callable
from pathlib import Path

from cdmsense.sim.driver import FirmwareDriver
from cdmsense.sim.firmware import REPLUG_CAUSES, REPLUG_KINDS, ReplugKind, ResetCause

log = logging.getLogger(__name__)

READ_CHUNK_BYTES = 4096


class PtyTwin:
    """One twin firmware on one (replaceable) pseudo-terminal."""

    def __init__(
        self,
        driver: FirmwareDriver,
        link: Path | None = None,
        *,
        reset_on_replug: bool = True,
        replug: ReplugKind = "power",
        on_new_pty: Callable[[str], None] | None = None,
    ) -> None:
        if replug not in REPLUG_KINDS:
            raise ValueError(f"replug {replug!r} is not one of {', '.join(REPLUG_KINDS)}")
        self.driver = driver
        self.link = link
        self.reset_on_replug = reset_on_replug
        self.replug_kind: ReplugKind = replug
        self._on_new_pty = on_new_pty
        self._master: int | None = None
        self._slave: int | None = None
        self._path: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.tx_dropped_bytes = 0
        self.read_errors = 0

    @property
    def path(self) -> str | None:
        """The slave device path of the current pty (``None`` while unplugged)."""
        return self._path

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def open(self) -> str:
        """Create the pty (and the symlink) now, without a running loop; its slave path."""
        if self._path is None:
            self._open_pty()
        assert self._path is not None
        return self._path

    async def run(self) -> None:
        """Serve the firmware on the pty until cancelled; closes the pty and removes the link."""
        self._loop = asyncio.get_running_loop()
        try:
            if self._master is None:
                self._open_pty()
            self._attach()
            await self.driver.run(self._write)
        finally:
            self._close_pty(remove_link=True)
            self._loop = None

    def unplug(self) -> None:
        """Pull the cable: close the pty (the daemon's port fails) and remove the symlink."""
        self._close_pty(remove_link=True)

    def replug(self, kind: ReplugKind | None = None) -> str:
        """Plug back in: a new pty, the symlink re-pointed at it; its slave path. The firmware
        reboots as ``kind`` (default: the twin's ``replug``) says."""
        if self._master is not None:
            self._close_pty(remove_link=False)
        if self.reset_on_replug:
            self.driver.reset_firmware(REPLUG_CAUSES[kind or self.replug_kind])
        path = self._open_pty()
        self._attach()
        return path

    def reset_firmware(self, cause: ResetCause = "ext") -> None:
        """Press the reset button (or restart the board for another ``cause``, e.g.
        ``"brownout"``): the firmware reboots and says HELLO, then EVT RESET."""
        self.driver.reset_firmware(cause)
        self.driver.feed(b"")  # wake the driver so the boot output goes out now

    # --- internals ----------------------------------------------------------------------------

    def _open_pty(self) -> str:
        master, slave = os.openpty()
        try:
            tty.setraw(slave)
            os.set_blocking(master, False)
            path = os.ttyname(slave)
            if self.link is not None:
                _repoint_symlink(self.link, path)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave, self._path = master, slave, path
        log.info("twin firmware on %s%s", path,
                 f" (link {self.link})" if self.link is not None else "")
        if self._on_new_pty is not None:
            self._on_new_pty(path)
        return path

    def _attach(self) -> None:
        if self._loop is not None and self._master is not None:
            self._loop.add_reader(self._master, self._on_readable)
            self.driver.feed(b"")

    def _close_pty(self, *, remove_link: bool) -> None:
        master, slave, path = self._master, self._slave, self._path
        self._master = self._slave = self._path = None
        if master is not None:
            if self._loop is not None:
                self._loop.remove_reader(master)
            os.close(master)
        if slave is not None:
            os.close(slave)
        if remove_link and self.link is not None and path is not None:
            with contextlib.suppress(FileNotFoundError, OSError):
                if os.readlink(self.link) == path:
                    self.link.unlink()

    def _on_readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, READ_CHUNK_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            # Cannot happen while we hold the slave open; never spin on it if it does.
            self.read_errors += 1
            log.warning("twin pty %s read failed: %s; input detached", self._path, exc)
            if self._loop is not None:
                self._loop.remove_reader(self._master)
            return
        if data:
            self.driver.feed(data)

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return  # unplugged: the bytes go nowhere
        try:
            sent = os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            log.debug("twin pty %s write failed: %s", self._path, exc)
            sent = 0
        self.tx_dropped_bytes += len(data) - sent


def _repoint_symlink(link: Path, target: str) -> None:
    """Make ``link`` point at ``target`` atomically; refuse to replace a non-symlink."""
    if link.exists() and not link.is_symlink():
        raise FileExistsError(f"{link} exists and is not a symlink; not replacing it")
    link.parent.mkdir(parents=True, exist_ok=True)
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, link)
