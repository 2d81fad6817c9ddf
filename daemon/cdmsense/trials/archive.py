"""A campaign's archive: one zip with the paper-layout CSVs, the full CSVs and a manifest.

Layout inside the zip::

    manifest.json
    paper/01_s1_r1_trial7.csv     exactly E_L,E_R,R_L,R_R,x1,y1,...,x5,y5
    full/01_s1_r1_trial7.csv      every column the store holds

``manifest.json`` records the campaign's parameters, every trial's spec, state, reason and row
count, the firmware HELLO, the rig (or twin) identity, the calibration in use, the software
version and the sha256 of every CSV.

Only trials that ran are in the archive (they started, recorded rows or a recording): a trial
that never ran (still queued, or aborted before it started, as in an aborted campaign) has no
files; the manifest lists it
under ``not_in_archive`` with its state and reason, and ``complete`` says whether every trial
of the campaign is in. Files are written with mode 0644, and a download is named after what it
holds (:func:`download_name`: campaign id, label, date).

Downloads are served from finished files (:class:`CampaignArchives`): each archive is built
once for a given state of the campaign's data, into a temporary file renamed into place under
a name derived from that state, and never rewritten. Serving it by path is then consistent
(the size announced is the size sent), and parallel downloads are byte-identical.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
import os
import re
import tempfile
import time
import zipfile
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cdmsense import __version__
from cdmsense.store.db import Store, read_campaign_trials, read_rows
from cdmsense.store.export import FULL_COLUMNS, PAPER_COLUMNS, Layout, spec_depth_mm, to_csv
from cdmsense.store.records import CampaignRecord, TrialRecord
from cdmsense.trials.recording_files import add_trial_recording, trial_recording_stamp

ARCHIVE_FORMAT = "cdmsense-campaign-archive/1"
ARCHIVE_MODE = 0o644  # a dataset is shared: readable by the group and others, like a download
# A superseded snapshot of a running campaign is deleted this long after it was made, not at
# once: a download of it may still be reading it by path.
SUPERSEDED_KEEP_S = 600.0
TEMP_PREFIX = ".archive-"  # an archive being written, renamed into place when whole

log = logging.getLogger(__name__)


def trial_file_stem(pos: int, trial: TrialRecord, repeat: int) -> str:
    return f"{pos + 1:02d}_s{trial.section}_r{repeat}_trial{trial.id}"


def download_name(campaign: CampaignRecord) -> str:
    """``cdmsense-campaign-<id>-<label>-<YYYY-MM-DD>.zip``: what the archive holds, when made.

    The label is reduced to letters, digits and dashes (at most 40), the date is the day the
    campaign was created (UTC)."""
    slug = re.sub(r"[^a-z0-9]+", "-", campaign.label.lower()).strip("-")[:40].strip("-")
    day = datetime.fromtimestamp(campaign.created_at, UTC).strftime("%Y-%m-%d")
    return "-".join(part for part in ("cdmsense-campaign", str(campaign.id), slug, day)
                    if part) + ".zip"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def build_archive_files(store: Store, campaign_id: int, *,
                        created_at: float) -> dict[str, bytes]:
    """Every file of the archive by its path inside it (manifest last)."""
    conn = store.reader()
    try:
        campaign = store.campaign(campaign_id)
        if campaign is None:
            raise LookupError(f"no campaign {campaign_id}")
        trials = read_campaign_trials(conn, campaign_id)
        files: dict[str, bytes] = {}
        entries: list[dict[str, Any]] = []
        left_out: list[dict[str, Any]] = []
        repeats: dict[int, int] = {}
        for pos, trial in enumerate(trials):
            repeats[trial.section] = repeats.get(trial.section, 0) + 1
            stem = trial_file_stem(pos, trial, repeats[trial.section])
            rows = read_rows(conn, trial.id)
            ran = (rows or trial.started_at is not None
                   or trial_recording_stamp(store.path.parent, trial.id) is not None)
            if not ran:  # still queued, or aborted before it started: no empty CSVs
                left_out.append({"id": trial.id, "position": pos,
                                 "repeat": repeats[trial.section], "section": trial.section,
                                 "direction": trial.direction, "state": trial.state,
                                 "reason": trial.reason, "rows_expected": trial.total_rows})
                continue
            with_truth = sum(r.has_ground_truth for r in rows)
            entry: dict[str, Any] = {
                "id": trial.id, "position": pos, "repeat": repeats[trial.section],
                "section": trial.section, "direction": trial.direction, "label": trial.label,
                "state": trial.state, "reason": trial.reason, "spec": trial.spec,
                "depth_mm": spec_depth_mm(trial.spec),
                "rows": len(rows), "rows_expected": trial.total_rows,
                "rows_with_ground_truth": with_truth, "firmware": trial.rig,
                "started_at": trial.started_at, "ended_at": trial.ended_at, "files": {},
            }
            layout: Layout
            for layout in ("paper", "full"):
                path = f"{layout}/{stem}.csv"
                data = to_csv(rows, layout, spec_depth_mm(trial.spec)).encode()
                files[path] = data
                entry["files"][layout] = {"path": path, "sha256": _sha256(data),
                                          "bytes": len(data)}
            add_trial_recording(files, entry, store.path.parent, trial.id, stem)
            entries.append(entry)
    finally:
        conn.close()
    identity = campaign.identity or {}
    manifest: dict[str, Any] = {
        "format": ARCHIVE_FORMAT,
        "created_at": datetime.fromtimestamp(created_at, UTC).isoformat(),
        "software": {"name": "cdmsense", "version": __version__},
        "campaign": {"id": campaign.id, "label": campaign.label, "state": campaign.state,
                     "reason": campaign.reason, "spec": campaign.spec,
                     "started_at": campaign.started_at, "ended_at": campaign.ended_at},
        "firmware": identity.get("hello"),
        "rig": identity.get("rig"),
        "twin": identity.get("twin", identity.get("twin_parameters")),
        "calibration": identity.get("calibration"),
        "conversion": identity.get("conversion"),
        "identity": identity,
        "columns": {"paper": list(PAPER_COLUMNS), "full": list(FULL_COLUMNS)},
        "units": {"E_L": "mm", "E_R": "mm", "R_L": "ADC counts (0..1023)",
                  "R_R": "ADC counts (0..1023)", "x1..y5": "mm, tool frame",
                  "commanded_steps": "steps", "t_s": "s since the trial started"},
        "row_counts": {str(e["id"]): e["rows"] for e in entries},
        "total_rows": sum(e["rows"] for e in entries),
        "complete": not left_out and all(e["state"] == "completed" for e in entries),
        "trials_in_archive": len(entries),
        "trials_in_campaign": len(trials),
        "note": _coverage_note(campaign.state, entries, left_out),
        "trials": entries,
        "not_in_archive": left_out,
        "sha256": {path: _sha256(data) for path, data in files.items()},
    }
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=False).encode()
    return files


def _coverage_note(state: str, entries: list[dict[str, Any]],
                   left_out: list[dict[str, Any]]) -> str:
    """One sentence on what the archive holds of its campaign, for a reader of the manifest."""
    total = len(entries) + len(left_out)
    done = sum(e["state"] == "completed" for e in entries)
    text = f"campaign {state}: {len(entries)} of {total} trials ran and are in this archive " \
           f"({done} completed)"
    if left_out:
        text += f"; {len(left_out)} never ran and are not (listed in not_in_archive)"
    return text + "."


def write_archive(store: Store, campaign_id: int, out: Path, *, created_at: float,
                  replace: bool = True) -> Path:
    """Write the archive atomically (a temporary file renamed into place); returns ``out``.

    With ``replace=False`` an ``out`` that appeared meanwhile is kept and the new one dropped:
    two builders of one fingerprint (the REST download and the lab's publisher) then hand out
    the same bytes.
    """
    files = build_archive_files(store, campaign_id, created_at=created_at)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX, suffix=".zip", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
            stamp = datetime.fromtimestamp(created_at, UTC).timetuple()[:6]
            for path, data in files.items():
                # writestr(name, ...) would mark members 0600: unzip would make them private.
                member = zipfile.ZipInfo(path, date_time=stamp)
                member.external_attr = (0o100000 | ARCHIVE_MODE) << 16
                member.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(member, data)
        os.chmod(tmp, ARCHIVE_MODE)  # mkstemp makes it 0600: private to the daemon's user
        if replace:
            os.replace(tmp, out)
        else:
            with contextlib.suppress(FileExistsError):
                os.link(tmp, out)
            Path(tmp).unlink()
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def extract_archive(archive: Path, out_dir: Path) -> list[Path]:
    """Unpack an archive written by :func:`write_archive` (its paths are our own)."""
    written: list[Path] = []
    with zipfile.ZipFile(archive) as zf:
        for name in zf.namelist():
            target = (out_dir / name).resolve()
            if not target.is_relative_to(out_dir.resolve()):
                raise ValueError(f"archive member {name!r} escapes {out_dir}")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(zf.read(name))
            written.append(target)
    return written


def archive_fingerprint(store: Store, campaign_id: int) -> str:
    """A digest of everything an archive of the campaign is made from, as it stands now.

    Rows are only ever appended, so a trial's row count stands for its rows; the rest is the
    records' own fields and the size and time of each trial's MCAP recording. Two archives of
    the same fingerprint hold the same data.
    """
    campaign = store.campaign(campaign_id)
    if campaign is None:
        raise LookupError(f"no campaign {campaign_id}")
    state = {
        "format": ARCHIVE_FORMAT, "software": __version__,
        "campaign": [campaign.state, campaign.reason, campaign.label, campaign.spec,
                     campaign.started_at, campaign.ended_at, campaign.identity],
        "trials": [[t.id, t.state, t.reason, t.done_rows, t.total_rows, t.label, t.spec,
                    t.started_at, t.ended_at, t.rig, t.campaign_pos,
                    trial_recording_stamp(store.path.parent, t.id)]
                   for t in store.trials(campaign_id=campaign_id)],
    }
    return hashlib.sha256(json.dumps(state, sort_keys=True, default=str).encode()).hexdigest()


class CampaignArchives:
    """Each campaign's archive as a finished file in ``directory``, built once per state.

    Requests that arrive while an archive of the campaign is being built share that build
    (20 parallel downloads get one file); a request after it sees whether the data changed
    since, and builds again only if so. A finished campaign's archive is built once and kept.
    """

    def __init__(self, store: Store, directory: Path) -> None:
        self.store = store
        self.directory = directory
        self._building: dict[int, asyncio.Task[Path]] = {}

    def path_for(self, campaign_id: int, fingerprint: str) -> Path:
        return self.directory / f"campaign-{campaign_id}-{fingerprint[:20]}.zip"

    async def get(self, campaign_id: int) -> Path:
        """The path of a finished archive of the campaign as it stands (at most as old as a
        build that was running when this was asked). Raises ``LookupError`` for no campaign."""
        build = self._building.get(campaign_id)
        if build is None:
            path = self.path_for(campaign_id, archive_fingerprint(self.store, campaign_id))
            if path.is_file():
                return path
            build = asyncio.create_task(self._build(campaign_id, path),
                                        name=f"archive-campaign-{campaign_id}")
            self._building[campaign_id] = build

            def finished(task: asyncio.Task[Path]) -> None:
                if self._building.get(campaign_id) is task:
                    del self._building[campaign_id]

            build.add_done_callback(finished)
        return await asyncio.shield(build)

    async def _build(self, campaign_id: int, path: Path) -> Path:
        await asyncio.to_thread(write_archive, self.store, campaign_id, path,
                                created_at=time.time(), replace=False)
        await asyncio.to_thread(self._drop_superseded, campaign_id, path)
        return path

    def _drop_superseded(self, campaign_id: int, current: Path) -> None:
        now = time.time()
        for old in self.directory.glob(f"campaign-{campaign_id}-*.zip"):
            try:
                if old != current and now - old.stat().st_mtime > SUPERSEDED_KEEP_S:
                    old.unlink()
            except OSError as exc:  # gone already, or not ours to remove: not fatal
                log.debug("archive %s: not removed: %s", old, exc)

