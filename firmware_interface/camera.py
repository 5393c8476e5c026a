"""Camera sources: the app's one way in for frames, on the drone and in the simulator alike.

Everything goes through `cv2.VideoCapture`, chosen by the `source` string only,
so the simulator and the drone share every line of code here:

    "0" or 0, "/dev/video0"             V4L2 device (USB / UVC camera on the Jetson)
    "... ! appsink"                     GStreamer pipeline (CSI camera; needs an OpenCV built with GStreamer)
    "http://127.0.0.1:8081/stream.mjpg" MJPEG over HTTP (the simulator, IP cameras), "rtsp://…", "udp://…"
    "flight.mp4"                        a recorded video (dry-run), paced in real time or not

A background reader thread grabs continuously and keeps only the newest frame,
so the 15 Hz perception tick never reads frames that queued up in the driver,
FFmpeg or the socket while it was busy (a plain `cap.read()` at 15 Hz on a
30 Hz stream falls further behind every second).

A camera fault is one line from UDS (`CameraError`, or `error` on the source), not FFmpeg's or OpenCV's
log: importing this module quiets both (FFmpeg to AV_LOG_QUIET, OpenCV to errors only) unless the
environment already sets OPENCV_FFMPEG_LOGLEVEL / OPENCV_LOG_LEVEL (set them to diagnose a camera).
A device index outside 0..1023 is refused before OpenCV sees it.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol, cast, runtime_checkable

# FFmpeg prints a line per damaged packet (about 1,450 during one flight on a garbage stream). OpenCV reads
# OPENCV_FFMPEG_LOGLEVEL when its FFmpeg backend starts (the first capture), OPENCV_LOG_LEVEL at its first
# log line; both are set before importing cv2 all the same. -8 is AV_LOG_QUIET.
_QUIET_OPENCV = "OPENCV_LOG_LEVEL" not in os.environ
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

import cv2  # noqa: E402 - after the logging environment above
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from app.core.files import excerpt  # noqa: E402
from firmware_interface.camera_geometry import (  # noqa: E402
    VIRTUAL_HFOV_RAD,
    CameraGeometry,
    CameraModel,
    FramePreparer,
)

SourceKind = Literal["device", "pipeline", "stream", "file"]

if _QUIET_OPENCV:  # in case cv2 was imported (and its logger started) before this module
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

MAX_DEVICE_INDEX = 1023  # OpenCV takes a C int; V4L2 has nowhere near this many /dev/videoN

# V4L2 otherwise waits 10 s per frame of a stalled camera (OpenCV has no CAP_PROP_READ_TIMEOUT_MSEC for
# V4L2). OpenCV reads this once, at the first V4L2 read in the process, so import time is early enough.
if sys.platform.startswith("linux"):
    os.environ.setdefault("OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", "2")

_RECONNECT_PERIOD_S = 0.5
_MAX_READ_FAILURES = 3  # consecutive failed reads of a live source before it is reopened
_FAILED_READ_BACKOFF_S = 0.01  # a dead FFmpeg capture fails instantly: don't spin


class CameraError(RuntimeError):
    """A camera source could not be opened; the message is one line and names the source."""


@dataclass(frozen=True)
class Frame:
    """One camera frame as perception sees it.

    image_rgb: uint8 H×W×3, RGB, the network's camera (mapped by `camera_geometry.FramePreparer`); read-only.
    t_s: monotonic receive time in seconds (the reader thread's clock).
    seq: 1, 2, … per frame received by this source (gaps = frames the consumer skipped).
    source_t_s: position in a video file in seconds; None for live sources.
    """

    image_rgb: NDArray[np.uint8]
    t_s: float
    seq: int
    source_t_s: float | None = None
    native_hw: tuple[int, int] | None = None  # the captured image's height and width, before mapping


@runtime_checkable
class FrameSource(Protocol):
    """What the runtime needs from a camera. Thread-friendly, not async: call from a worker thread."""

    def open(self) -> None:
        """Start delivering frames; raises CameraError if the source cannot be opened."""

    def read_latest(self) -> Frame | None:
        """The newest frame received since the previous call, or None if there is none."""

    def wait_latest(self, timeout_s: float) -> Frame | None:
        """Like read_latest, but waits up to timeout_s for a frame (None on timeout, close or end)."""

    def close(self) -> None:
        """Stop delivering frames and join background threads. Idempotent."""


@dataclass(frozen=True)
class CameraSourceConfig:
    """Camera settings as they appear in the app's config file.

    source: device index ("0"), device path, GStreamer pipeline, URL or video file.
    realtime: files only. True plays at the file's frame rate and drops frames a slow
        consumer misses (like a live camera); False hands over every frame, as fast as
        the consumer reads them (dry-run). Live sources are always real time.
    open_timeout_s / read_timeout_s: network sources (FFmpeg); a stalled stream ends a
        read after read_timeout_s, and the reader then reconnects.
    """

    source: str
    width_px: int = 200
    height_px: int = 200
    fps: float = 30.0
    realtime: bool = True
    open_timeout_s: float = 3.0
    read_timeout_s: float = 1.0
    geometry: CameraGeometry = CameraGeometry()  # the lens and mount: frames are mapped to the network's camera


def classify_source(source: str | int) -> tuple[SourceKind, str | int]:
    """Which kind of source a config string names, and the argument for VideoCapture; CameraError for a
    device index outside 0..MAX_DEVICE_INDEX."""
    if isinstance(source, int):
        return "device", _device_index(source, source)
    s = source.strip()
    if s.isascii() and s.isdigit():
        return "device", _device_index(int(s) if len(s) <= 6 else MAX_DEVICE_INDEX + 1, source)
    if s.startswith("/dev/video"):
        return "device", s
    if "!" in s:
        return "pipeline", s
    if "://" in s:
        return "stream", s
    return "file", s


def _device_index(index: int, source: str | int) -> int:
    if isinstance(index, bool) or not 0 <= index <= MAX_DEVICE_INDEX:
        raise CameraError(f"camera source {excerpt(source)}: a device index must be 0..{MAX_DEVICE_INDEX}")
    return index


def _backend(kind: SourceKind) -> int:
    if kind == "device":
        return cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
    if kind == "pipeline":
        return cv2.CAP_GSTREAMER
    if kind == "stream":
        return cv2.CAP_FFMPEG
    return cv2.CAP_ANY  # files: FFmpeg, or OpenCV's image-sequence reader for "img_%04d.png"


def _u8(image: Any) -> NDArray[np.uint8]:
    """OpenCV's stubs type every image as "integer or floating"; a uint8 image stays uint8."""
    return cast(NDArray[np.uint8], image)


class OpenCVCamera:
    """A FrameSource over cv2.VideoCapture with a newest-frame-only reader thread.

    Health for a watchdog: `healthy` is False once a live source has failed
    repeatedly (it is then reopened every 0.5 s) or a file has ended; a stream
    that stalls without failing shows in `last_frame_age_s(now)`.
    """

    def __init__(
        self,
        source: str | int,
        width_px: int = 200,
        height_px: int = 200,
        fps: float = 30.0,
        *,
        realtime: bool = True,
        open_timeout_s: float = 3.0,
        read_timeout_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        geometry: CameraGeometry | None = None,
    ) -> None:
        """width_px × height_px: the frames handed over, a pinhole of the network's 90° field of view;
        `geometry`: the source's lens and mount (default: a 90° pinhole, no tilt)."""
        if width_px <= 0 or height_px <= 0 or not fps > 0:
            raise ValueError(f"camera size and fps must be positive, got {width_px}x{height_px} @ {fps}")
        self.source = source
        self.kind, self._target = classify_source(source)
        self.width_px, self.height_px, self.fps = width_px, height_px, fps
        self._prepare = FramePreparer(geometry or CameraGeometry(),
                                      CameraModel.pinhole(width_px, height_px, VIRTUAL_HFOV_RAD))
        self.realtime = realtime or self.kind != "file"
        self.open_timeout_s, self.read_timeout_s = open_timeout_s, read_timeout_s
        self._clock = clock
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cap: cv2.VideoCapture | None = None  # touched only by the reader thread once it runs
        self._slot: Frame | None = None
        self._last_t_s = -math.inf
        self._seq = 0
        self._connected = False
        self._ended = False
        self.frames_dropped = 0  # overwritten before any consumer read them
        self.error: str | None = None  # last problem, one line

    # -- FrameSource -------------------------------------------------------
    def open(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"camera {excerpt(self.source)} already open")
        self._cap = self._open_capture()  # raises CameraError
        self._connected, self._ended = True, False
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"camera-{self.kind}", daemon=True)
        self._thread.start()

    def read_latest(self) -> Frame | None:
        with self._cond:
            frame, self._slot = self._slot, None
            self._cond.notify_all()  # an unpaced file reader waits for the slot to empty
        return frame

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        thread, self._thread = self._thread, None
        if thread is not None:
            # The reader may be inside a blocking read or a reconnect: both end within their timeouts.
            thread.join(self.open_timeout_s + self.read_timeout_s + 2.0)
            if thread.is_alive():
                self.error = f"camera {excerpt(self.source)}: reader thread did not stop"
        elif self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> OpenCVCamera:
        if self._thread is None:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- extras for the runtime and dry-run --------------------------------
    def wait_latest(self, timeout_s: float) -> Frame | None:
        """Like read_latest, but waits up to timeout_s for a frame (None on timeout, close or end)."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._slot is not None or self._stop.is_set() or self._ended, timeout=timeout_s
            )
        return self.read_latest()

    @property
    def healthy(self) -> bool:
        """Open, connected, and not at the end of a file."""
        t = self._thread
        return t is not None and t.is_alive() and self._connected and not self._ended

    @property
    def ended(self) -> bool:
        """A file source has delivered its last frame to the reader."""
        return self._ended

    def last_frame_age_s(self, now: float | None = None) -> float:
        """Seconds since the reader last received a frame (inf before the first)."""
        return (self._clock() if now is None else now) - self._last_t_s

    # -- reader thread -----------------------------------------------------
    def _open_capture(self) -> cv2.VideoCapture:
        api = _backend(self.kind)
        if self.kind == "file" and "%" not in str(self._target) and not os.path.isfile(str(self._target)):
            raise CameraError(f"cannot open camera source {excerpt(self.source)}: no such file")
        if self.kind == "stream":
            params = [
                cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(self.open_timeout_s * 1000),
                cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.read_timeout_s * 1000),
            ]  # fmt: skip
            cap = cv2.VideoCapture(self._target, api, params)
        else:
            cap = cv2.VideoCapture(self._target, api)
        if not cap.isOpened():
            cap.release()
            backend = _api_name(api)
            raise CameraError(f"cannot open camera source {excerpt(self.source)} ({self.kind}, backend {backend})")
        if self.kind == "device":
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # fewer driver buffers, fresher frames
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        return cap

    def _run(self) -> None:
        failures = 0
        file_fps = self._file_fps()
        t_start, n_read = self._clock(), 0
        try:
            while not self._stop.is_set():
                if self._cap is None:
                    if self._stop.wait(_RECONNECT_PERIOD_S):
                        break
                    self._reconnect()
                    continue
                ok, image = self._cap.read()
                now = self._clock()
                if not ok or image is None:
                    if self.kind == "file":
                        self._ended = True
                        break
                    failures += 1
                    if failures >= _MAX_READ_FAILURES:
                        self.error = f"camera {excerpt(self.source)}: {failures} failed reads, reconnecting"
                        self._drop_capture()
                        failures = 0
                    else:
                        self._stop.wait(_FAILED_READ_BACKOFF_S)
                    continue
                failures = 0
                source_t_s = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if self.kind == "file" else None
                self._deliver(_u8(image), now, source_t_s)
                n_read += 1
                if self.kind == "file" and self.realtime:
                    # Pace by frame index, not by sleep-per-frame, so decode time does not accumulate drift.
                    self._stop.wait(max(0.0, t_start + n_read / file_fps - self._clock()))
        finally:
            if self._cap is not None:
                self._cap.release()
                self._cap = None
            self._connected = False
            with self._cond:
                self._cond.notify_all()

    def _deliver(self, image: NDArray[np.uint8], now: float, source_t_s: float | None) -> None:
        rgb = self._prepare(image)
        rgb.flags.writeable = False  # frames are shared, frozen messages
        with self._cond:
            if not self.realtime:  # unpaced file: hand over every frame, as fast as it is taken
                self._cond.wait_for(lambda: self._slot is None or self._stop.is_set())
            if self._slot is not None:
                self.frames_dropped += 1
            self._seq += 1
            self._slot = Frame(rgb, now, self._seq, source_t_s, (int(image.shape[0]), int(image.shape[1])))
            self._last_t_s = now
            self._cond.notify_all()

    def _drop_capture(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self._connected = False

    def _reconnect(self) -> None:
        try:
            self._cap = self._open_capture()
        except CameraError as e:
            self.error = str(e)
            return
        self._connected = True
        self.error = None

    def _file_fps(self) -> float:
        if self.kind != "file" or self._cap is None:
            return self.fps
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        return fps if math.isfinite(fps) and fps > 0 else self.fps


def _api_name(api: int) -> str:
    try:
        return cv2.videoio_registry.getBackendName(api)
    except cv2.error:
        return "ANY" if api == cv2.CAP_ANY else str(api)


def open_camera(cfg: CameraSourceConfig) -> OpenCVCamera:
    """Build the camera a config names and open it (raises CameraError with a one-line message)."""
    cam = OpenCVCamera(
        cfg.source,
        cfg.width_px,
        cfg.height_px,
        cfg.fps,
        realtime=cfg.realtime,
        open_timeout_s=cfg.open_timeout_s,
        read_timeout_s=cfg.read_timeout_s,
        geometry=cfg.geometry,
    )
    cam.open()
    return cam
