"""The simulator's camera over real loopback TCP, read by the app's OpenCVCamera as it reads any IP camera.

These test behaviour, not speed: timing bounds are generous and only catch hangs and stale frames.
"""

from __future__ import annotations

import errno
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from firmware_interface.camera import (
    CameraError,
    CameraSourceConfig,
    Frame,
    FrameSource,
    OpenCVCamera,
    classify_source,
    open_camera,
)
from sim_bridge.px4.camera_stream import MjpegStreamServer, bench_stream

RED = (230, 20, 20)
BLUE = (20, 20, 230)
GREEN = (20, 200, 20)
JPEG_TOL = 25  # per-channel error allowed after JPEG on a flat colour


class Publisher:
    """Publishes frames at ~30 Hz: flat `colour`, plus a bar along the bottom whose length counts frames."""

    def __init__(self, server: MjpegStreamServer, height_px: int = 240, width_px: int = 320) -> None:
        self.server, self.h, self.w = server, height_px, width_px
        self.colour: tuple[int, int, int] = RED
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-publisher", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.count += 1
            img = np.empty((self.h, self.w, 3), np.uint8)
            img[:] = self.colour
            img[-20:, :] = 0
            img[-20:, : self.count % self.w] = 255
            self.server.publish(img, time.monotonic())
            self._stop.wait(1 / 30)

    def __enter__(self) -> Publisher:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)


@pytest.fixture
def server() -> Iterator[MjpegStreamServer]:
    srv = MjpegStreamServer().start()
    try:
        yield srv
    finally:
        srv.close()


def centre_colour(frame: Frame) -> np.ndarray:
    h, w = frame.image_rgb.shape[:2]
    return frame.image_rgb[h // 4 : h // 2, w // 4 : 3 * w // 4].reshape(-1, 3).mean(axis=0)


def is_colour(frame: Frame, rgb: tuple[int, int, int]) -> bool:
    return bool(np.all(np.abs(centre_colour(frame) - np.asarray(rgb)) < JPEG_TOL))


def bar_length(frame: Frame) -> int:
    row = frame.image_rgb[-3, :, :].mean(axis=1)
    return int((row > 127).sum())


def wait_frame(cam: OpenCVCamera, timeout_s: float = 3.0) -> Frame:
    frame = cam.wait_latest(timeout_s)
    assert frame is not None, f"no frame within {timeout_s} s"
    return frame


def free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def test_classify_source() -> None:
    assert classify_source(0) == ("device", 0)
    assert classify_source(" 2 ") == ("device", 2)
    assert classify_source("/dev/video1") == ("device", "/dev/video1")
    assert classify_source("nvarguscamerasrc ! appsink")[0] == "pipeline"
    assert classify_source("http://127.0.0.1:8081/stream.mjpg")[0] == "stream"
    assert classify_source("rtsp://cam/live")[0] == "stream"
    assert classify_source("flight.mp4") == ("file", "flight.mp4")


def test_stream_delivers_rgb_frames_resized(server: MjpegStreamServer) -> None:
    assert server.url == f"http://127.0.0.1:{server.port}/stream.mjpg"
    with Publisher(server), OpenCVCamera(server.url, width_px=200, height_px=200) as cam:
        assert isinstance(cam, FrameSource)
        frames = [wait_frame(cam) for _ in range(5)]
        assert cam.healthy
    for f in frames:
        assert f.image_rgb.shape == (200, 200, 3) and f.image_rgb.dtype == np.uint8
        assert not f.image_rgb.flags.writeable
        assert is_colour(f, RED), centre_colour(f)  # red stays red: no BGR/RGB swap on either side
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    assert [f.t_s for f in frames] == sorted(f.t_s for f in frames)
    # the frame counter moves: these are live frames, not one frame repeated
    assert bar_length(frames[-1]) != bar_length(frames[0])


@pytest.mark.slow
def test_newest_frame_wins_over_buffered_ones(server: MjpegStreamServer) -> None:
    with Publisher(server) as pub, OpenCVCamera(server.url) as cam:
        wait_frame(cam)
        time.sleep(1.0)  # a busy consumer: ~30 frames arrive unread
        assert cam.frames_dropped >= 10
        stale = cam.read_latest()
        assert stale is not None and cam.read_latest() is None  # one frame per call, then nothing new
        pub.colour = BLUE
        t_switch = time.monotonic()
        while True:
            frame = cam.wait_latest(0.1)
            if frame is not None and is_colour(frame, BLUE):
                break
            assert time.monotonic() - t_switch < 0.5, "new colour not seen within 0.5 s: stale frames"
            time.sleep(0.05)
        assert cam.last_frame_age_s() < 0.5


def test_unreachable_url_raises_quickly() -> None:
    url = f"http://127.0.0.1:{free_port()}/stream.mjpg"
    t0 = time.monotonic()
    with pytest.raises(CameraError) as info:
        OpenCVCamera(url, open_timeout_s=1.0).open()
    assert time.monotonic() - t0 < 3.0
    msg = str(info.value)
    assert url in msg and "\n" not in msg
    assert isinstance(info.value, RuntimeError)


def test_silent_server_times_out_on_open() -> None:
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    try:
        url = f"http://127.0.0.1:{listener.getsockname()[1]}/stream.mjpg"
        t0 = time.monotonic()
        with pytest.raises(CameraError):
            OpenCVCamera(url, open_timeout_s=0.5).open()
        assert time.monotonic() - t0 < 3.0
    finally:
        listener.close()


@pytest.mark.parametrize("source", ["99", "/dev/video99", "/nonexistent/flight.mp4"])
def test_bogus_source_raises_one_line(source: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(CameraError) as info:
        open_camera(CameraSourceConfig(source=source))
    assert time.monotonic() - t0 < 3.0
    assert repr(source) in str(info.value) and "\n" not in str(info.value)


def test_port_in_use_raises(server: MjpegStreamServer) -> None:
    with pytest.raises(OSError) as info:
        MjpegStreamServer(port=server.port).start()
    assert info.value.errno == errno.EADDRINUSE
    assert str(server.port) in str(info.value)


def test_http_paths(server: MjpegStreamServer) -> None:
    base = f"http://127.0.0.1:{server.port}"
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(f"{base}/frame.jpg", timeout=2)  # nothing published yet
    assert info.value.code == 503
    server.publish(np.full((50, 60, 3), GREEN, np.uint8), 1.0)
    with urllib.request.urlopen(f"{base}/frame.jpg", timeout=2) as resp:
        img = cv2.imdecode(np.frombuffer(resp.read(), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (50, 60, 3)
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(f"{base}/other", timeout=2)
    assert info.value.code == 404
    with pytest.raises(ValueError):
        server.publish(np.zeros((10, 10), np.float32), 0.0)  # type: ignore[arg-type]


def test_close_joins_all_threads() -> None:
    before = set(threading.enumerate())
    srv = MjpegStreamServer().start()
    with Publisher(srv):
        cam = OpenCVCamera(srv.url)
        cam.open()
        wait_frame(cam)
        # a second client that connects and then never reads must not stall close()
        stuck = socket.create_connection(("127.0.0.1", srv.port))
        stuck.sendall(b"GET /stream.mjpg HTTP/1.0\r\n\r\n")
        time.sleep(0.3)
        assert srv.client_count == 2
        t0 = time.monotonic()
        cam.close()
        srv.close()
        assert time.monotonic() - t0 < 5.0
    stuck.close()
    cam.close()
    srv.close()  # idempotent
    leaked = [t for t in set(threading.enumerate()) - before if t.is_alive()]
    assert not leaked, leaked
    assert not cam.healthy


@pytest.mark.slow
def test_stream_loss_is_visible_and_reconnects() -> None:
    srv = MjpegStreamServer().start()
    port = srv.port
    try:
        with Publisher(srv), OpenCVCamera(srv.url, open_timeout_s=1.0, read_timeout_s=0.5) as cam:
            wait_frame(cam)
            srv.close()  # the simulator goes away
            deadline = time.monotonic() + 3.0
            while cam.healthy:
                assert time.monotonic() < deadline, "camera still healthy after its stream ended"
                time.sleep(0.05)
            assert cam.error and "\n" not in cam.error
            srv = MjpegStreamServer(port=port).start()  # the simulator comes back on the same port
            with Publisher(srv) as pub:
                pub.colour = GREEN
                deadline = time.monotonic() + 5.0
                while True:
                    frame = cam.wait_latest(0.2)
                    if frame is not None and is_colour(frame, GREEN):
                        break
                    assert time.monotonic() < deadline, "camera did not reconnect"
                assert cam.healthy
    finally:
        srv.close()


@pytest.mark.parametrize(("fourcc", "suffix"), [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_video_file_every_frame_unpaced(tmp_path: Path, fourcc: str, suffix: str) -> None:
    path = tmp_path / f"flight{suffix}"
    colours = [RED, GREEN, BLUE] * 8
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (160, 120))
    assert writer.isOpened()
    for rgb in colours:
        writer.write(np.full((120, 160, 3), rgb[::-1], np.uint8))  # VideoWriter takes BGR
    writer.release()

    frames: list[Frame] = []
    t0 = time.monotonic()
    with OpenCVCamera(str(path), width_px=200, height_px=200, realtime=False) as cam:
        time.sleep(0.2)  # a slow consumer loses nothing in unpaced mode
        while (f := cam.wait_latest(2.0)) is not None:
            frames.append(f)
        assert cam.ended and not cam.healthy
    assert time.monotonic() - t0 < 5.0
    assert len(frames) == len(colours) and cam.frames_dropped == 0
    assert [f.seq for f in frames] == list(range(1, len(colours) + 1))
    for f, rgb in zip(frames, colours, strict=True):
        assert f.image_rgb.shape == (200, 200, 3)
        assert is_colour(f, rgb), (centre_colour(f), rgb)
    source_t = [f.source_t_s for f in frames]
    assert all(t is not None for t in source_t) and source_t == sorted(source_t)  # type: ignore[type-var]


def test_video_file_realtime_is_paced(tmp_path: Path) -> None:
    path = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (64, 48))
    for i in range(10):
        writer.write(np.full((48, 64, 3), 20 * i, np.uint8))
    writer.release()
    t0 = time.monotonic()
    with OpenCVCamera(str(path), width_px=64, height_px=48) as cam:  # realtime: 10 frames at 20 fps ≈ 0.5 s
        last = None
        while not cam.ended:
            last = cam.wait_latest(1.0) or last
        elapsed = time.monotonic() - t0
    assert 0.35 < elapsed < 3.0
    assert last is not None and last.image_rgb.shape == (48, 64, 3)


@pytest.mark.slow
def test_bench_stream_smoke() -> None:
    result = bench_stream(seconds=1.0)
    assert result["fps_delivered"] > 10
    assert result["latency_median_ms"] < 100
