"""Checkpoint format constants and file identity, torch-free so the onnxruntime path never imports torch."""

from __future__ import annotations

import hashlib
from pathlib import Path

from app.core.files import UserFileError, check_user_file, shown_path

MODEL_VERSION = 1
CHECKPOINT_FORMAT = "uds-model"
MAX_WEIGHTS_FILE_BYTES = 64 << 20  # a weights file (.onnx, .pt, .npz); the shipped ones are under 1.5 MB


class ModelLoadError(ValueError):
    """A checkpoint that is missing, corrupt, of another architecture or version: one line for the CLI."""


def check_weights_file(path: str | Path, what: str = "weights file", max_bytes: int = MAX_WEIGHTS_FILE_BYTES) -> None:
    """A weights file another library will open: ModelLoadError "no such {what}" when it is missing (or a
    directory), and one line naming why when it is a FIFO, a device or larger than `max_bytes`."""
    p = Path(path)
    try:
        missing = not p.exists() or p.is_dir()
    except (OSError, ValueError) as exc:  # e.g. a name too long for the file system
        reason = getattr(exc, "strerror", None) or type(exc).__name__
        raise ModelLoadError(f"{shown_path(p)}: cannot read ({reason})") from None
    if missing:
        raise ModelLoadError(f"{shown_path(p)}: no such {what}")
    try:
        check_user_file(p, max_bytes, what)
    except UserFileError as exc:
        raise ModelLoadError(str(exc)) from None


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes: how a checkpoint names the weights it was trained on or exported from."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
