"""Errors the rig link raises; each says which device and which command."""

from __future__ import annotations


class RigError(Exception):
    """Something went wrong talking to the rig."""


class LinkDown(RigError):
    """The link is not connected (never was, or was lost while waiting)."""


class CommandTimeout(RigError):
    """No ACK (or no DONE) arrived in time."""


class DoneTimeout(CommandTimeout):
    """The command was accepted (ACK OK) but its DONE did not come in time."""


class CommandRejected(RigError):
    """The firmware answered ``ACK id,ERR,reason``."""

    def __init__(self, command: str, reason: str) -> None:
        super().__init__(f"rig refused {command}: {reason}")
        self.command = command
        self.reason = reason


class MotionInterrupted(RigError):
    """An e-stop, watchdog or reset ended a motion before its DONE."""
