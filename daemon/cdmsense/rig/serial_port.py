"""A real serial port (or any pyserial URL) through pyserial-asyncio."""

from __future__ import annotations

import asyncio
import contextlib

import serial
import serial_asyncio

from cdmsense.rig.port import Port, PortClosed

DEFAULT_BAUD = 115200


class SerialPort:
    """A :class:`~cdmsense.rig.port.Port` on an open pyserial-asyncio stream pair."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, name: str):
        self._reader = reader
        self._writer = writer
        self._name = name

    async def read(self) -> bytes:
        try:
            data = await self._reader.read(4096)
        except (OSError, serial.SerialException) as exc:
            raise PortClosed(f"{self._name}: {exc}") from exc
        if not data:
            raise PortClosed(f"{self._name}: end of stream (device gone)")
        return data

    async def write(self, data: bytes) -> None:
        if self._writer.is_closing():
            raise PortClosed(f"{self._name}: port closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except (OSError, serial.SerialException) as exc:
            raise PortClosed(f"{self._name}: {exc}") from exc

    async def close(self) -> None:
        self._writer.close()
        with contextlib.suppress(OSError, serial.SerialException, ConnectionError):
            await self._writer.wait_closed()


class SerialPortOpener:
    """Opens a device path (``/dev/ttyACM0``, a symlink to a pty) or a pyserial URL, 8N1."""

    def __init__(self, url: str, baudrate: int = DEFAULT_BAUD) -> None:
        self.url = url
        self.baudrate = baudrate
        self.description = url

    async def open(self) -> Port:
        try:
            reader, writer = await serial_asyncio.open_serial_connection(
                url=self.url,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
            )
        except (serial.SerialException, ValueError) as exc:
            raise OSError(f"cannot open serial port {self.url}: {exc}") from exc
        return SerialPort(reader, writer, self.url)
