"""``--rig replay:FILE``: load a recording, and play it back as the rig and the camera.

:func:`load_replay` reads the samples, the rig's identity and the trial rows (blocking, once,
before the daemon starts); the :class:`ReplaySession` holds the shared timeline that the
dashboard's pause, seek and speed controls move.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Metadata

from cdmsense import protocol as p
from cdmsense.recording import topics as tp
from cdmsense.recording.reader import iter_records
from cdmsense.recording.replay_camera import ReplayCameraSource
from cdmsense.recording.replay_port import ReplayPortOpener, TimedSample
from cdmsense.recording.timeline import Timeline

log = logging.getLogger(__name__)


class ReplayError(ValueError):
    """The file cannot be replayed (missing, not MCAP, no samples)."""


@dataclass(frozen=True, slots=True)
class RecordedRow:
    """A trial row of the recording and the seqs of the samples it averaged."""

    trial_id: int
    index: int
    first_seq: int
    last_seq: int
    row: dict[str, Any]


@dataclass(slots=True)
class ReplaySession:
    path: Path
    timeline: Timeline
    opener: ReplayPortOpener
    info: dict[str, Any]
    rows: list[RecordedRow] = field(default_factory=list)
    trials: dict[int, dict[str, Any]] = field(default_factory=dict)  # recorded trial metadata
    images: int = 0

    def camera_source(self) -> ReplayCameraSource | None:
        return ReplayCameraSource(self.path, self.timeline) if self.images else None

    def status(self) -> dict[str, Any]:
        return {"file": str(self.path), "samples": len(self.opener.samples),
                "images": self.images, "rows": len(self.rows),
                **self.timeline.status()}


def load_replay(path: Path, speed: float = 1.0) -> ReplaySession:
    """Read what the replay needs from a recording (blocking)."""
    if not path.is_file():
        raise ReplayError(f"replay: no such recording {path}")
    channels: dict[int, str] = {}
    samples: list[TimedSample] = []
    rows: list[RecordedRow] = []
    metadata: dict[str, str] = {}
    trials: dict[int, dict[str, Any]] = {}  # a run's file: one metadata record per trial
    images = 0
    first_ns: int | None = None
    last_ns = 0
    try:
        for record in iter_records(path):
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Metadata) and record.name == tp.METADATA_NAME:
                metadata = dict(record.metadata)
            elif isinstance(record, Metadata) and record.name == tp.TRIAL_METADATA_NAME:
                seen = _json(record.metadata.get("trial", ""))
                if isinstance(seen, dict) and isinstance(seen.get("id"), int):
                    trials[seen["id"]] = seen
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic == tp.SAMPLE:
                    samples.append(TimedSample(record.log_time, _sample(record.data)))
                elif topic == tp.IMAGE:
                    images += 1
                elif topic == tp.TRIAL_ROW:
                    row = _row(record.data)
                    if row is not None:
                        rows.append(row)
                else:
                    continue
                first_ns = record.log_time if first_ns is None else min(first_ns,
                                                                        record.log_time)
                last_ns = max(last_ns, record.log_time)
    except (ValueError, KeyError, OSError) as exc:
        raise ReplayError(f"replay: {path} is not a CDMSense recording: {exc}") from None
    if not samples or first_ns is None:
        raise ReplayError(f"replay: {path} holds no rig samples ({tp.SAMPLE})")
    samples.sort(key=lambda s: s.log_ns)
    info = {k: _json(v) for k, v in metadata.items()}
    hello_info = info.get("hello") if isinstance(info.get("hello"), dict) else {}
    assert isinstance(hello_info, dict)
    hello = p.Hello(name="replay", fw_version=str(hello_info.get("fw_version", "recorded"))
                    .replace(",", " ") or "recorded", protocol=p.PROTOCOL_VERSION)
    timeline = Timeline(first_ns, last_ns, speed=speed, paused=True)  # until the link opens
    opener = ReplayPortOpener(str(path), samples, hello, timeline)
    trial = info.get("trial")
    if isinstance(trial, dict) and isinstance(trial.get("id"), int):
        trials[trial["id"]] = trial
    log.info("replay %s: %d samples, %d camera frames, %d trial rows, %.1f s at %gx",
             path, len(samples), images, len(rows), timeline.duration_s, speed)
    return ReplaySession(path, timeline, opener, info, rows, trials, images)


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def _sample(data: bytes) -> p.Sample:
    d = json.loads(data)
    return p.Sample(int(d["seq"]), int(d["t_ms"]), float(d["rl"]), float(d["rr"]), int(d["el"]),
                    int(d["er"]), int(d["ma"]), int(d["mb"]), int(d["flags"]))


def _row(data: bytes) -> RecordedRow | None:
    d = json.loads(data)
    seqs = d.get("sample_seqs")
    if not (isinstance(seqs, list) and len(seqs) == 2 and isinstance(d.get("trial_id"), int)):
        return None
    row = d.get("row") or {}
    return RecordedRow(d["trial_id"], int(row.get("index", d.get("index", 0))), int(seqs[0]),
                       int(seqs[1]), row)
