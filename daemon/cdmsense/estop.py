"""The daemon's e-stop latch (DESIGN §7; ISO 13850 / IEC 60204-1 stop category 0 semantics).

One :class:`EStopLatch` per daemon. A STOP from any source (REST, the dashboard, the rig's own
button, the firmware watchdog) :meth:`~EStopLatch.engage`\\ s it; it stays engaged until
:meth:`~EStopLatch.reset`, the one named action that clears it, and a reset moves nothing by
itself. While it is engaged :meth:`~EStopLatch.refusal` says why motion is refused; the rig link,
the trial manager and the API all ask it. Subscribers (the trial manager, the event hub) hear of
every engagement and reset synchronously, before :meth:`~EStopLatch.engage` returns.

The latch is kept in a small JSON file when given a path, so a daemon restarted while latched is
still latched: a restart is not a reset.

No I/O beyond that file, no asyncio: the bottom layer, importable from anywhere.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

log = logging.getLogger(__name__)

# rest: POST /api/rig/stop; dashboard: the same, from the dashboard's button or Esc key;
# firmware: the rig reported an e-stop (its button, a driver fault, a STOP from elsewhere);
# watchdog: the firmware stopped because the host fell silent; daemon: the daemon itself;
# nats: the lab's cdm.<rig>.cmd.estop (the hub's STOP, docs/fleet.md); restart: the rig restarted
# without keeping its actuator counts while the tendons were pulled (rig/reset_watch.py).
Source = Literal["rest", "dashboard", "firmware", "watchdog", "daemon", "nats", "restart"]
SOURCES: tuple[Source, ...] = ("rest", "dashboard", "firmware", "watchdog", "daemon", "nats",
                               "restart")
# Every reason a trial ends for because of the latch starts with this (campaigns look for it).
REASON_PREFIX = "e-stop"
STATE_FILENAME = "estop.json"


class EStopLatched(Exception):
    """A motion command while the e-stop is latched (the API answers 409 with this text)."""


@dataclass(frozen=True, slots=True)
class Engagement:
    """Who or what latched the e-stop, and when (wall-clock seconds)."""

    source: Source
    detail: str
    by: str = ""  # the client's address for a REST STOP
    via: str = ""  # what the client said it was (the dashboard's button or its Esc key)
    at: float = field(default_factory=time.time)

    def describe(self) -> str:
        who = f" from {self.by}" if self.by else ""
        via = f" ({self.via})" if self.via else ""
        clock = time.strftime("%H:%M:%S", time.localtime(self.at))
        return f"{self.source}{who}{via} at {clock}: {self.detail}"


@dataclass(frozen=True, slots=True)
class Reset:
    by: str
    at: float = field(default_factory=time.time)


@dataclass(frozen=True, slots=True)
class LatchEvent:
    """What subscribers hear: ``engaged`` (with the engagement) or ``reset``."""

    kind: Literal["engaged", "reset"]
    engagement: Engagement | None
    status: dict[str, Any]


Listener = Callable[[LatchEvent], None]


class EStopLatch:
    """Engaged by any STOP, cleared only by :meth:`reset`."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self._engagement: Engagement | None = None
        self._latest: Engagement | None = None  # kept after a reset (engaged_since)
        self._last_reset: Reset | None = None
        self._listeners: list[Listener] = []
        self.engaged_total: dict[Source, int] = dict.fromkeys(SOURCES, 0)
        self.resets_total = 0
        self.repeats_total = 0  # STOPs (and e-stop reports) while already latched
        self.stop_requests: dict[str, int] = {"sent": 0, "rate_limited": 0, "link_down": 0}
        self._load()

    # --- state --------------------------------------------------------------------------------

    @property
    def engaged(self) -> bool:
        return self._engagement is not None

    @property
    def engagement(self) -> Engagement | None:
        return self._engagement

    @property
    def engagements(self) -> int:
        """How many times it has latched since the daemon started (a reset does not undo one)."""
        return sum(self.engaged_total.values())

    def engaged_since(self, engagements: int) -> Engagement | None:
        """The engagement in force, or else the latest one since :attr:`engagements` was
        ``engagements``, even if reset meanwhile: work begun before a STOP (a campaign being
        created off the loop) is held by it, although the operator reset the latch before the
        work landed."""
        if self._engagement is not None:
            return self._engagement
        return self._latest if self.engagements != engagements else None

    def refusal(self) -> str | None:
        """Why motion is refused now (the latch named, and how to clear it); ``None`` if not."""
        e = self._engagement
        if e is None:
            return None
        return (f"e-stop latched ({e.describe()}); nothing moves until POST /api/rig/reset "
                "(with the token)")

    def check(self, command: str) -> None:
        """Raise :class:`EStopLatched` naming the latch when ``command`` would move the rig."""
        why = self.refusal()
        if why is not None:
            raise EStopLatched(f"{command} refused: {why}")

    def status(self) -> dict[str, Any]:
        """JSON-ready, for ``/api/status``, ``/ws/events`` and ``/metrics``."""
        e = self._engagement
        r = self._last_reset
        return {
            "state": "estopped" if e is not None else "ready",
            "latched": e is not None,
            "source": None if e is None else e.source,
            "detail": None if e is None else e.detail,
            "by": None if e is None else e.by,
            "via": None if e is None else e.via,
            "at": None if e is None else e.at,
            "since_s": None if e is None else round(max(0.0, time.time() - e.at), 3),
            "last_reset": None if r is None else {"by": r.by, "at": r.at},
            "engaged_total": sum(self.engaged_total.values()),
        }

    # --- transitions --------------------------------------------------------------------------

    def engage(self, source: Source, detail: str, *, by: str = "", via: str = "") -> bool:
        """Latch (if not latched already); ``True`` when this call latched it.

        A STOP while latched changes nothing: the first engagement is the one on record.
        """
        if self._engagement is not None:
            self.repeats_total += 1
            return False
        engagement = Engagement(source, detail, by=by, via=via)
        self._engagement = self._latest = engagement
        self.engaged_total[source] += 1
        log.warning("E-STOP latched: %s", engagement.describe())
        self._save()
        self._notify(LatchEvent("engaged", engagement, self.status()))
        return True

    def reset(self, by: str) -> bool:
        """Clear the latch; moves nothing. ``True`` when it was latched."""
        if self._engagement is None:
            return False
        was = self._engagement
        self._engagement = None
        self._last_reset = Reset(by)
        self.resets_total += 1
        log.warning("E-STOP reset by %s (it was latched by %s)", by, was.describe())
        self._save()
        self._notify(LatchEvent("reset", was, self.status()))
        return True

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener`` on every engagement and reset; returns the unsubscribe function."""
        self._listeners.append(listener)

        def unsubscribe() -> None:
            if listener in self._listeners:
                self._listeners.remove(listener)

        return unsubscribe

    def _notify(self, event: LatchEvent) -> None:
        for listener in tuple(self._listeners):
            try:
                listener(event)
            except Exception:  # one listener's fault must not keep the others from hearing it
                log.exception("e-stop: a listener failed on %s", event.kind)

    # --- persistence --------------------------------------------------------------------------

    def _load(self) -> None:
        if self.path is None:
            return
        if not self.path.exists():
            # Made now, while there is room: a disk that fills up later can still take the
            # latch's state, written over this file's own block (_save).
            self._save()
            return
        try:
            data = json.loads(self.path.read_text())
            raw = data.get("engagement")
            if raw is not None:
                engagement = Engagement(**raw)
                if engagement.source not in SOURCES:
                    raise ValueError(f"unknown source {engagement.source!r}")
                self._engagement = replace(
                    engagement, detail=f"{engagement.detail} (latched before the daemon "
                                       "restarted)")
                log.warning("E-STOP still latched from before the restart: %s",
                            engagement.describe())
        except (OSError, ValueError, TypeError) as exc:
            # Unreadable is treated as latched: a safety state is never lost to a bad file.
            self._engagement = Engagement("daemon", f"the saved e-stop state in {self.path} "
                                                      f"is unreadable ({exc})")
            log.error("e-stop: %s; latched until reset", self._engagement.detail)

    def _save(self) -> None:
        if self.path is None:
            return
        payload = {"engagement": None if self._engagement is None else asdict(self._engagement)}
        tmp = self.path.with_name(self.path.name + ".tmp")
        # A few hundred bytes, written only on engage and reset: cheap enough for the loop.
        text = json.dumps(payload)
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            try:
                # A full disk has no block for a new file: the old one's is written over. Not
                # atomic, but a torn file reads as latched (_load), the safe side.
                with self.path.open("r+", encoding="utf-8") as f:
                    f.write(text)
                    f.truncate()
            except OSError:
                log.error("e-stop: could not save the latch state to %s: %s", self.path, exc)
            else:
                log.warning("e-stop: the latch state was written over %s in place (%s)",
                            self.path, exc)


def cause_of_device_event(detail: str) -> tuple[Source, str] | None:
    """The latch source for a firmware ``EVT`` (``"ESTOP input"``, ``"WATCHDOG silent"``)."""
    kind = detail.split(" ", 1)[0].upper()
    if kind == "ESTOP":
        return "firmware", f"EVT {detail} from the rig"
    if kind == "WATCHDOG":
        return "watchdog", f"EVT {detail}: the firmware watchdog stopped the actuators"
    return None
