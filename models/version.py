"""Checkpoint format constants and file identity, torch-free so the onnxruntime path never imports torch."""

from __future__ import annotations

import hashlib
from pathlib import Path

MODEL_VERSION = 1
CHECKPOINT_FORMAT = "uds-model"


class ModelLoadError(ValueError):
    """A checkpoint that is missing, corrupt, of another architecture or version: one line for the CLI."""


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes: how a checkpoint names the weights it was trained on or exported from."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
