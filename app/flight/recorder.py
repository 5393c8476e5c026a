"""The `--record` option: a recording folder from which `uds replay` re-runs every perception tick.

    DIR/meta.json        format, version, the flight's config, the gate priors, the models' identity, the log
    DIR/frames/SEQ.png   every camera frame a tick used, lossless (the network's 200×200 RGB input)
    DIR/ticks.jsonl      per perception tick: its time, the mission phase, the frame's seq / time / native
                         size, and the telemetry the tick read (every field)
    DIR/telemetry.jsonl  the telemetry the 50 Hz setpoint step read, at every step

Frames are encoded and written by a background thread, never in the perception tick: a slow disk drops
frames (counted in meta.json's `frames_dropped`), it never slows the flight. The JSON lines are written
as they come, line-buffered; the flight log itself stays where `[log] dir` puts it (meta.json names it).
"""

from __future__ import annotations

import json
import math
import queue
import threading
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np

from firmware_interface.camera import Frame
from firmware_interface.protocol import VehicleTelemetry

RECORDING_FORMAT = "uds-recording"
RECORDING_VERSION = 1
QUEUE_FRAMES = 64  # frames waiting for the disk before new ones are dropped


def recording_meta(config: Any, priors: list[tuple[np.ndarray, float]], models: Any, planner: str,
                   switcher: str | None = None) -> dict[str, Any]:
    """What `uds replay` needs beside the ticks: the config (a dataclass), the gate priors the pipeline flew
    with, the models' identity (a dataclass), the planner and the switcher file when it is not the config's."""
    from app.flight.flight_log import json_ready

    return {"config": json_ready(asdict(config)), "priors": [[np.asarray(p, float).tolist(), float(y)]
                                                             for p, y in priors],
            "models": json_ready(asdict(models)) if models is not None else None, "planner": planner,
            "switcher": switcher}


def telemetry_record(tel: VehicleTelemetry) -> dict[str, Any]:
    """Every field of `tel` as JSON-ready values (NaN as null, enums by name)."""
    out: dict[str, Any] = {}
    for k, v in asdict(tel).items():
        if isinstance(v, np.ndarray):
            v = [None if not math.isfinite(x) else x for x in v.tolist()]
        elif isinstance(v, float) and not math.isfinite(v):
            v = None
        elif hasattr(v, "name") and hasattr(v, "value"):
            v = v.name
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


class FlightRecorder:
    """Writes one flight's recording folder (see the module's docstring)."""

    def __init__(self, folder: Path, meta: dict[str, Any]) -> None:
        self.folder = folder
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        self._meta = {"format": RECORDING_FORMAT, "version": RECORDING_VERSION, **meta}
        self._write_meta()
        self._ticks: IO[str] = open(folder / "ticks.jsonl", "w", buffering=1, encoding="utf-8")  # noqa: SIM115
        self._telemetry: IO[str] = open(folder / "telemetry.jsonl", "w", buffering=1,  # noqa: SIM115
                                        encoding="utf-8")
        self._lock = threading.Lock()
        self._queue: queue.Queue[tuple[int, np.ndarray] | None] = queue.Queue(QUEUE_FRAMES)
        self._saved: set[int] = set()
        self.frames_written = 0
        self.frames_dropped = 0
        self.failure: str | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._write_frames, name="uds-recorder", daemon=True)
        self._thread.start()

    def _write_meta(self) -> None:
        (self.folder / "meta.json").write_text(json.dumps(self._meta, indent=2, default=str) + "\n")

    def _line(self, fh: IO[str], rec: dict[str, Any]) -> None:
        if self.failure is not None:
            return
        try:
            fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        except (OSError, ValueError) as exc:  # a full disk stops the recording, never the flight
            self.failure = str(exc)

    def tick(self, t_s: float, phase: str, frame: Frame | None, tel: VehicleTelemetry) -> None:
        """One perception tick's inputs (called from the perception worker, before the tick runs)."""
        if frame is not None and frame.seq not in self._saved:
            self._saved.add(frame.seq)
            try:
                self._queue.put_nowait((frame.seq, frame.image_rgb))
            except queue.Full:
                self.frames_dropped += 1
        rec = {"t_s": t_s, "phase": phase,
               "frame_seq": None if frame is None else frame.seq, "frame_t_s": None if frame is None else frame.t_s,
               "native_hw": None if frame is None or frame.native_hw is None else list(frame.native_hw),
               "telemetry": telemetry_record(tel)}
        with self._lock:
            self._line(self._ticks, rec)

    def step(self, t_s: float, tel: VehicleTelemetry) -> None:
        """The telemetry one setpoint step read (50 Hz)."""
        with self._lock:
            self._line(self._telemetry, {"t_s": t_s, "telemetry": telemetry_record(tel)})

    def _write_frames(self) -> None:
        import cv2

        while True:
            item = self._queue.get()
            if item is None:
                return
            seq, rgb = item
            try:
                ok = cv2.imwrite(str(self.folder / "frames" / f"{seq:07d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                if ok:
                    self.frames_written += 1
                else:
                    self.frames_dropped += 1
            except cv2.error:
                self.frames_dropped += 1

    def close(self, log_path: Path | None = None) -> None:
        """Finish the frames and write meta.json's totals (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join(timeout=30.0)
        with self._lock:
            for fh in (self._ticks, self._telemetry):
                try:
                    fh.close()
                except OSError:
                    pass
        self._meta.update(frames_written=self.frames_written, frames_dropped=self.frames_dropped,
                          failure=self.failure, log=None if log_path is None else str(log_path))
        try:
            self._write_meta()
        except OSError:
            pass


def read_frame(folder: Path, seq: int) -> np.ndarray | None:
    """A recorded frame as RGB uint8, None when it was not written."""
    import cv2

    img = cv2.imread(str(folder / "frames" / f"{seq:07d}.png"), cv2.IMREAD_COLOR)
    return None if img is None else np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
