"""The `--record` option: every new frame the perception tick sees, written to an MP4 beside the flight log."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from firmware_interface.camera import Frame


class FrameRecorder:
    """Writes each new frame the perception tick sees to an MP4 (the `--record` option)."""

    def __init__(self, path: Path, fps: float) -> None:
        import cv2

        self._cv2 = cv2
        self._path = path
        self._fps = fps
        self._writer: Any = None
        self._seq = -1

    def write(self, frame: Frame) -> None:
        if frame.seq == self._seq:
            return
        self._seq = frame.seq
        img = frame.image_rgb
        if self._writer is None:
            h, w = img.shape[:2]
            self._writer = self._cv2.VideoWriter(str(self._path), self._cv2.VideoWriter.fourcc(*"mp4v"),
                                                 self._fps, (w, h))
        self._writer.write(self._cv2.cvtColor(img, self._cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
