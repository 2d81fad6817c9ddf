"""The recorder's writing thread: MCAP files with zstd chunks, flushed at least every second.

The loop puts items into one bounded hand-off (:mod:`.handoff`: never blocking, ~2 µs; a full
one drops the item and counts it); this thread encodes them and appends them to every open
file. A chunk is closed, compressed and handed to the OS at least every
``flush_interval_s``, so a SIGKILL loses at most the chunk in progress, and the file up to
there reads back (:mod:`.reader`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

from mcap.writer import CompressionType, Writer

from cdmsense.recording import topics as tp
from cdmsense.recording.encode import Encoded, Encoder
from cdmsense.recording.handoff import HandOff
from cdmsense.recording.reader import iter_records

log = logging.getLogger(__name__)

CHUNK_BYTES = 512 * 1024


@dataclass(frozen=True, slots=True)
class OpenFile:
    key: str
    path: Path
    metadata: dict[str, Any]
    carry_over: bool = False  # a resumed trial: copy what the file already holds first


@dataclass(frozen=True, slots=True)
class CloseFile:
    key: str


class Item(NamedTuple):
    """A tuple, not a dataclass: made on the loop for every sample, so it must be cheap."""

    kind: str  # "sample" | "estimate" | "image" | "event"
    log_ns: int
    payload: Any


@dataclass(slots=True)
class _File:
    path: Path
    stream: IO[bytes]
    writer: Writer
    channels: dict[str, int] = field(default_factory=dict)
    messages: int = 0
    dirty: bool = False

    def channel(self, topic: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            t = tp.TOPICS[topic]
            sid = self.writer.register_schema(t.schema_name, "jsonschema", t.schema_bytes)
            cid = self.writer.register_channel(topic, "json", sid)
            self.channels[topic] = cid
        return cid

    def add(self, message: Encoded) -> None:
        self.writer.add_message(self.channel(message.topic), message.log_ns, message.data,
                                message.log_ns)
        self.messages += 1
        self.dirty = True


class _Stop:
    pass


Task = OpenFile | CloseFile | Item | _Stop


class FileWriterThread:
    """Owns the open MCAP files; every method but :meth:`run` may be called from the loop."""

    def __init__(self, encoder: Encoder, *, queue_size: int = 16384,
                 flush_interval_s: float = 1.0, chunk_bytes: int = CHUNK_BYTES,
                 on_closed: Callable[[str, Path, int], None] | None = None) -> None:
        self.encoder = encoder
        self.flush_interval_s = flush_interval_s
        self.chunk_bytes = chunk_bytes
        self.on_closed = on_closed
        self._queue: HandOff[Task] = HandOff(queue_size, poll_s=0.01)
        self._files: dict[str, _File] = {}
        self._thread: threading.Thread | None = None
        self.written = 0
        self.errors = 0
        self.failed = 0  # files ended early because the file system refused them
        self.last_error: str | None = None
        self.open_paths: dict[str, Path] = {}

    # --- from the loop ------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="mcap-writer", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Finish every file (footer and summary) and end the thread (blocking, bounded)."""
        if self._thread is None:
            return
        self._queue.put_always(_Stop())
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("recorder: the MCAP writer did not finish within %.0f s", timeout_s)
        self._thread = None

    def put(self, task: Task) -> bool:
        return self._queue.put(task)

    def control(self, task: OpenFile | CloseFile) -> None:
        """Opening and closing are never dropped, and keep their place among the items."""
        self._queue.put_always(task)

    @property
    def dropped(self) -> int:
        return self._queue.dropped

    @property
    def pending(self) -> int:
        return len(self._queue)

    # --- the thread ---------------------------------------------------------------------------

    def run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval_s
        try:
            while True:
                timeout = max(0.0, next_flush - time.monotonic())
                task = self._queue.get(timeout)
                if isinstance(task, _Stop):
                    break
                if task is not None:
                    self._handle(task)
                now = time.monotonic()
                if now >= next_flush:
                    self._guarded(self._flush_all, time.time_ns())
                    next_flush = now + self.flush_interval_s
        finally:
            for key in list(self._files):
                self._guarded(self._close, key)

    def _guarded(self, work: Callable[..., None], *args: Any) -> None:
        """Run ``work``; an error is counted and logged, never the end of the thread (which
        would silently stop every later recording: a full disk once was enough)."""
        try:
            work(*args)
        except Exception:
            self.errors += 1
            log.exception("recorder: %s failed", getattr(work, "__name__", "work"))

    def _handle(self, task: Task) -> None:
        try:
            if isinstance(task, Item):
                self._write(self._encode(task))
            elif isinstance(task, OpenFile):
                self._open(task)
            elif isinstance(task, CloseFile):
                self._write(self.encoder.rows(time.time_ns(), force=True))
                self._close(task.key)
        except OSError as exc:  # opening a file on a full disk, say: that file is not made
            self.errors += 1
            self.last_error = f"{type(task).__name__}: {exc}"
            log.error("recorder: could not handle %s: %s", type(task).__name__, exc)
        except Exception:
            self.errors += 1
            log.exception("recorder: could not handle %s", type(task).__name__)

    def _encode(self, item: Item) -> Iterable[Encoded]:
        match item.kind:
            case "sample":
                return self.encoder.sample(item.log_ns, item.payload)
            case "estimate":
                return self.encoder.estimate(item.log_ns, item.payload)
            case "image":
                return self.encoder.image(item.log_ns, item.payload)
            case "event":
                return self.encoder.event(item.log_ns, item.payload)
        raise ValueError(f"unknown recording item {item.kind!r}")

    def _write(self, messages: Iterable[Encoded]) -> None:
        for message in messages:
            for key, f in list(self._files.items()):
                try:
                    f.add(message)
                except OSError as exc:  # a chunk the disk did not take
                    self._abandon(key, self._files.pop(key), exc)
            self.written += 1

    def _abandon(self, key: str, f: _File, exc: OSError) -> None:
        """End a file the file system refused (a full disk): it keeps what reached the disk
        and reads back up to its last whole chunk, as after a kill; logged once, counted;
        the other files and every later one are written as before."""
        self.open_paths.pop(key, None)
        self.errors += 1
        self.failed += 1
        self.last_error = f"{f.path}: {exc}"
        cause = "the disk is full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else str(exc)
        log.error("recording %s stopped at %d messages: %s could not be written (%s); it "
                  "reads back up to its last whole chunk, later recordings go on", key,
                  f.messages, f.path, cause)
        with contextlib.suppress(OSError):
            f.stream.close()  # the buffered bytes cannot be written either; the fd is freed

    def _open(self, task: OpenFile) -> None:
        if task.key in self._files:
            self._close(task.key)
        task.path.parent.mkdir(parents=True, exist_ok=True)
        previous: Path | None = None
        if task.carry_over:
            previous = task.path.with_name(task.path.name + ".previous")
            if previous.exists():
                # The daemon stopped while it carried this over before: the file set aside is
                # the whole earlier part, the one beside it only the start of a copy of it.
                log.warning("recording %s: carrying over %s, set aside when the daemon last "
                            "stopped during a carry-over", task.key, previous)
            elif task.path.exists():
                os.replace(task.path, previous)
            else:
                previous = None
        try:
            f = self._start_file(task, previous)
        except OSError:
            # Not made (a full disk): the status must not call it open, and a resumed trial's
            # earlier part goes back where the next attempt will look for it.
            self.open_paths.pop(task.key, None)
            if previous is not None:
                with contextlib.suppress(OSError):
                    os.replace(previous, task.path)
            raise
        trial = task.metadata.get("trial")
        if isinstance(trial, dict):
            for key, other in list(self._files.items()):  # the run's file holds this trial too
                try:
                    other.writer.add_metadata(tp.TRIAL_METADATA_NAME,
                                              {"trial": json.dumps(trial)})
                except OSError as exc:
                    self._abandon(key, self._files.pop(key), exc)
        self._files[task.key] = f
        self.open_paths[task.key] = task.path
        if previous is not None:
            previous.unlink()
        log.info("recording %s to %s", task.key, task.path)

    def _start_file(self, task: OpenFile, previous: Path | None) -> _File:
        stream = task.path.open("wb")
        try:
            writer = Writer(stream, chunk_size=self.chunk_bytes,
                            compression=CompressionType.ZSTD)
            writer.start(profile=tp.PROFILE, library="cdmsense")
            writer.add_metadata(tp.METADATA_NAME, {k: json.dumps(v) for k, v in
                                                   task.metadata.items()})
            f = _File(task.path, stream, writer)
            if previous is not None:
                _copy_messages(previous, f)
            f.writer.flush()  # type: ignore[no-untyped-call]
        except BaseException:
            with contextlib.suppress(OSError):
                stream.close()
            raise
        return f

    def _close(self, key: str) -> None:
        f = self._files.pop(key, None)
        self.open_paths.pop(key, None)
        if f is None:
            return
        try:
            f.writer.finish()  # type: ignore[no-untyped-call]
        except OSError as exc:
            self._abandon(key, f, exc)
            return
        finally:
            with contextlib.suppress(OSError):
                f.stream.close()
        log.info("recording %s finished: %s (%d messages)", key, f.path, f.messages)
        if self.on_closed is not None:
            self.on_closed(key, f.path, f.messages)

    def _flush_all(self, now_ns: int) -> None:
        self._write(self.encoder.rows(now_ns, force=False))
        for key, f in list(self._files.items()):
            if f.dirty:
                try:
                    f.writer.flush()  # type: ignore[no-untyped-call]  # ends the chunk, writes it and its index, flushes the stream
                except OSError as exc:
                    self._abandon(key, self._files.pop(key), exc)
                    continue
                f.dirty = False


def _copy_messages(source: Path, into: _File) -> None:
    """A resumed trial's earlier part, message by message (its file may have been cut off)."""
    from mcap.records import Channel, Message

    topics: dict[int, str] = {}
    for record in iter_records(source):
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message) and topics.get(record.channel_id) in tp.TOPICS:
            into.add(Encoded(topics[record.channel_id], record.log_time, record.data))
