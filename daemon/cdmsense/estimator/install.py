"""Installing an uploaded model into the user's model folder, checked before it is visible.

The ONNX file, its sidecar and any figures are written to a staging folder inside the target
folder, loaded there exactly as the estimator would load them
(:func:`~cdmsense.estimator.state.load_model`, stateful or not: sidecar format, sha256, ONNX
Runtime, input/output names and widths, a trial inference), and only then renamed into place,
sidecar last-but-one and the ONNX file last, so a scan never sees half a model. Anything wrong
raises :class:`~cdmsense.estimator.sidecar.ModelError` and leaves the folder as it was. """

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from cdmsense.estimator.estimator import FIGURES
from cdmsense.estimator.sidecar import ModelError
from cdmsense.estimator.state import load_model

# An upload being checked: a folder a kill leaves is removed at the next start (compose).
STAGING_PREFIX = ".upload-"
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FILE_MODE = 0o644  # models are read by whoever runs the daemon, and shared like datasets


class ModelExists(ModelError):
    """A model of that name is already in the user's folder (and replacing was not asked)."""


@dataclass(frozen=True, slots=True)
class Upload:
    """What a client sent: the two files a model is, and optional figures by name."""

    name: str
    onnx: bytes
    sidecar: bytes
    figures: dict[str, bytes]


def check_name(name: str) -> str:
    if not NAME_PATTERN.fullmatch(name):
        raise ModelError(f"model name {name[:80]!r}: 1..64 letters, digits, '_' or '-', "
                         "starting with a letter or digit")
    return name


def install_model(upload: Upload, folder: Path, *, replace: bool = False) -> Path:
    """Check ``upload`` as the estimator would and move it into ``folder``; the ONNX path.

    Blocking (writes files, builds an ONNX Runtime session): call it from a thread.
    """
    name = check_name(upload.name)
    try:
        sidecar = json.loads(upload.sidecar)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{name}.json: not a JSON sidecar ({exc})") from exc
    if not isinstance(sidecar, dict):
        raise ModelError(f"{name}.json: a sidecar is a JSON object")
    for fig, data in upload.figures.items():
        if not data.startswith(PNG_MAGIC):
            raise ModelError(f"{name}.{fig}.png: not a PNG image")
    target = folder / f"{name}.onnx"
    if target.exists() and not replace:
        raise ModelExists(f"a model named {name!r} is already in {folder}; upload with "
                          "replace=true to replace it")
    folder.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=folder))
    try:
        files = {f"{name}.{fig}.png": data for fig, data in upload.figures.items()}
        # The sidecar names its model: the stored one says the name it is installed under.
        sidecar["name"] = name
        sidecar["onnx"] = target.name
        files[f"{name}.json"] = (json.dumps(sidecar, indent=2) + "\n").encode()
        files[target.name] = upload.onnx
        for filename, data in files.items():
            path = staging / filename
            path.write_bytes(data)
            path.chmod(FILE_MODE)
        load_model(staging / target.name)  # raises ModelError naming what is wrong
        for filename in files:  # the ONNX file last: a scan sees the model only when whole
            os.replace(staging / filename, folder / filename)
        for fig in FIGURES:  # a replaced model's old figures are not the new one's
            if fig not in upload.figures:
                (folder / f"{name}.{fig}.png").unlink(missing_ok=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target

