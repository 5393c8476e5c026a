"""The simulator's camera, served the way an IP camera serves it: MJPEG over HTTP.

The flight app must reach the simulated camera through configuration alone
(there is no `if sim:` in the app), so the renderer's frames leave the
simulator as `multipart/x-mixed-replace` JPEG parts on `/stream.mjpg`, which
`cv2.VideoCapture("http://127.0.0.1:PORT/stream.mjpg")` opens with its FFMPEG
backend — the same call that opens `/dev/video0` or an RTSP camera on the drone.

Each part carries `Content-Length`, which lets FFmpeg's mpjpeg demuxer hand a
frame over as soon as its bytes arrive instead of waiting for the next boundary
(measured: ~0.6 ms publish → read on loopback). Each client always gets the
newest frame: a slow client skips frames, nothing queues in this process.

    with MjpegStreamServer().start() as cam:
        cam.publish(image_rgb, t_s)      # from the render loop, any thread
        print(cam.url)                   # give this to the app's camera config
"""

from __future__ import annotations

import errno
import http.server
import json
import math
import socket
import socketserver
import threading
import time
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from sim_bridge.world.camera_sim import SimCamera
from sim_bridge.world.vehicle import SimVehicle

if TYPE_CHECKING:
    from sim_bridge.px4.fake_px4 import FakePx4

BOUNDARY = "uds-frame"
STREAM_PATH = "/stream.mjpg"
SNAPSHOT_PATH = "/frame.jpg"
_CLIENT_SOCKET_TIMEOUT_S = 2.0  # a client that stops reading cannot pin a handler thread forever
_JOIN_TIMEOUT_S = 3.0


class _Latest:
    """The newest encoded part, shared by all client threads (one slot: newer frames replace older)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.part: bytes = b""  # the full multipart chunk: boundary, headers, JPEG, CRLF
        self.jpeg: bytes = b""
        self.seq = 0
        self.closed = False


class _Handler(http.server.BaseHTTPRequestHandler):
    server: _HttpServer
    protocol_version = "HTTP/1.0"  # one stream per connection, closed at the end
    timeout = _CLIENT_SOCKET_TIMEOUT_S

    def log_message(self, format: str, *args: Any) -> None:
        pass  # a camera that logs every request would drown the simulator's output

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path == STREAM_PATH:
            self._stream()
        elif path == SNAPSHOT_PATH:
            self._snapshot()
        else:
            self.send_error(404, f"only {STREAM_PATH} and {SNAPSHOT_PATH} are served")

    def _snapshot(self) -> None:
        latest = self.server.latest
        with latest.cond:
            jpeg = latest.jpeg
        if not jpeg:
            self.send_error(503, "no frame published yet")
            return
        self.send_response(200)
        self.send_header("Content-Type", "image/jpeg")
        self.send_header("Content-Length", str(len(jpeg)))
        self.end_headers()
        self.wfile.write(jpeg)

    def _stream(self) -> None:
        latest = self.server.latest
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, no-store")
        self.send_header("Pragma", "no-cache")
        self.send_header("Connection", "close")
        self.end_headers()
        sent_seq = 0
        try:
            while True:
                with latest.cond:
                    # The newest frame goes out at once on connect, so the client's
                    # probe at open does not wait for the next render.
                    latest.cond.wait_for(lambda s=sent_seq: latest.closed or latest.seq != s, timeout=0.5)
                    if latest.closed:
                        return
                    if latest.seq == sent_seq:
                        continue
                    part, sent_seq = latest.part, latest.seq
                self.connection.sendall(part)
        except OSError:
            pass  # client went away (reset, broken pipe, send timeout): its thread just ends


class _HttpServer(socketserver.ThreadingMixIn, http.server.HTTPServer):
    daemon_threads = True  # a stuck client never keeps the interpreter alive
    allow_reuse_address = True  # TIME_WAIT reuse only; Linux still refuses a port someone listens on

    def __init__(self, addr: tuple[str, int], latest: _Latest) -> None:
        self.latest = latest
        self.handler_threads: list[threading.Thread] = []
        self.connections: set[socket.socket] = set()
        self.lock = threading.Lock()
        super().__init__(addr, _Handler)

    def server_bind(self) -> None:
        # HTTPServer.server_bind calls socket.getfqdn(), a reverse DNS lookup that can stall for seconds.
        socketserver.TCPServer.server_bind(self)
        host, port = self.server_address[:2]
        self.server_name, self.server_port = str(host), int(port)

    def process_request(self, request: Any, client_address: Any) -> None:
        # Track handler threads ourselves: ThreadingMixIn does not keep daemon threads to join.
        t = threading.Thread(
            target=self._handle, args=(request, client_address), name="mjpeg-client", daemon=True
        )
        with self.lock:
            self.handler_threads = [h for h in self.handler_threads if h.is_alive()]
            self.handler_threads.append(t)
            self.connections.add(request)
        t.start()

    def _handle(self, request: socket.socket, client_address: Any) -> None:
        try:
            self.finish_request(request, client_address)
        except Exception:  # one bad client must not take the camera down
            pass
        finally:
            with self.lock:
                self.connections.discard(request)
            self.shutdown_request(request)


class MjpegStreamServer:
    """MJPEG-over-HTTP camera endpoint for the simulator's rendered frames.

    `publish()` encodes each frame once (JPEG, `jpeg_quality`) and wakes every
    client; clients always receive the newest frame and skip the ones they were
    too slow for. `t_s` (simulator monotonic seconds) rides along in an
    `X-Timestamp` part header, which OpenCV ignores and other clients may use.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, jpeg_quality: int = 90) -> None:
        if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) or not 1 <= jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be an integer in 1..100, got {jpeg_quality!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"camera stream port must be an integer in 0..65535 (0: ephemeral), got {port!r}")
        if not isinstance(host, str) or not host:
            raise ValueError(f"camera stream host must be a non-empty string, got {host!r}")
        self.host = host
        self._requested_port = port
        self.jpeg_quality = jpeg_quality
        self._latest = _Latest()
        self._server: _HttpServer | None = None
        self._thread: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------
    def start(self) -> MjpegStreamServer:
        """Bind and serve. Raises OSError (errno EADDRINUSE, …) naming the address when binding fails."""
        if self._server is not None:
            raise RuntimeError("MjpegStreamServer already started")
        try:
            self._server = _HttpServer((self.host, self._requested_port), self._latest)
        except OSError as e:
            code = e.errno if e.errno is not None else errno.EADDRINUSE
            raise OSError(
                code, f"camera stream cannot bind {self.host}:{self._requested_port}: {e.strerror or e}"
            ) from e
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.1}, name="mjpeg-accept", daemon=True
        )
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop accepting, end every client stream and join all threads. Idempotent."""
        server, self._server = self._server, None
        if server is None:
            return
        with self._latest.cond:
            self._latest.closed = True
            self._latest.cond.notify_all()
        server.shutdown()  # returns once serve_forever has left its loop
        server.server_close()
        with server.lock:
            conns, threads = list(server.connections), list(server.handler_threads)
        for conn in conns:  # unblocks a handler stuck in sendall to a client that stopped reading
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for t in threads:
            t.join(_JOIN_TIMEOUT_S)
        if self._thread is not None:
            self._thread.join(_JOIN_TIMEOUT_S)
            self._thread = None

    def __enter__(self) -> MjpegStreamServer:
        return self if self._server is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- addresses ---------------------------------------------------------
    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("MjpegStreamServer not started")
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        """What the app's camera config takes as `source`."""
        return f"http://{self.host}:{self.port}{STREAM_PATH}"

    @property
    def last_jpeg_bytes(self) -> int:
        with self._latest.cond:
            return len(self._latest.jpeg)

    @property
    def client_count(self) -> int:
        server = self._server
        if server is None:
            return 0
        with server.lock:
            return len(server.connections)

    # -- frames ------------------------------------------------------------
    def publish(self, image_rgb: NDArray[np.uint8], t_s: float) -> None:
        """Encode one RGB uint8 H×W×3 frame and hand it to every client (callable from any thread)."""
        if image_rgb.dtype != np.uint8 or image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"expected uint8 H×W×3 RGB, got {image_rgb.dtype} {image_rgb.shape}")
        bgr = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2BGR)  # OpenCV encoders take BGR
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        jpeg = buf.tobytes()
        # The whole part is built once here, not once per client.
        head = (
            f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
            f"X-Timestamp: {t_s:.6f}\r\n\r\n"
        ).encode("ascii")
        part = head + jpeg + b"\r\n"
        with self._latest.cond:
            self._latest.part, self._latest.jpeg = part, jpeg
            self._latest.seq += 1
            self._latest.cond.notify_all()


# -- benchmark ---------------------------------------------------------------
_SEQ_BITS = 16
_SEQ_CELL_PX = 12  # 16 cells of 12 px = 192 px: fits a 200 px wide frame, survives JPEG as pure black/white


def _stamp_seq(img: NDArray[np.uint8], seq: int) -> None:
    """Write seq into the top rows as black/white cells, so latency is matched per frame after JPEG."""
    for b in range(_SEQ_BITS):
        img[:_SEQ_CELL_PX, b * _SEQ_CELL_PX : (b + 1) * _SEQ_CELL_PX] = 255 if (seq >> b) & 1 else 0


def _read_seq(img: NDArray[np.uint8]) -> int:
    c = _SEQ_CELL_PX // 2
    return sum(1 << b for b in range(_SEQ_BITS) if img[c, b * _SEQ_CELL_PX + c].mean() > 127)


def bench_stream(seconds: float = 3.0, fps: float = 30.0, size_px: int = 200) -> dict[str, float]:
    """Publish size×size frames at `fps` over loopback and read them with the app's camera.

    Latency is publish() → the frame being available from `read_latest()`
    (the reader thread's receive time; consumers here wait on it, so no poll delay).
    """
    from firmware_interface.camera import OpenCVCamera  # local: the simulator itself does not depend on the app

    sent: dict[int, float] = {}
    stop = threading.Event()
    latencies: list[float] = []
    encode_s: list[float] = []
    jpeg_bytes: list[int] = []
    with MjpegStreamServer().start() as server:

        def publisher() -> None:
            seq, period, t_next = 0, 1.0 / fps, time.monotonic()
            rng = np.random.default_rng(0)
            # Blurred noise: textured like a rendered scene, so the JPEG size is realistic.
            noise = rng.integers(0, 256, (size_px, size_px, 3), dtype=np.uint8)
            base = cv2.GaussianBlur(noise, (0, 0), 2.0)
            while not stop.is_set():
                seq += 1
                img = base.copy()
                _stamp_seq(img, seq)
                t0 = time.monotonic()
                sent[seq % (1 << _SEQ_BITS)] = t0
                server.publish(img, t0)
                encode_s.append(time.monotonic() - t0)
                jpeg_bytes.append(server.last_jpeg_bytes)
                t_next += period
                stop.wait(max(0.0, t_next - time.monotonic()))

        pub = threading.Thread(target=publisher, name="bench-publisher", daemon=True)
        pub.start()
        cam = OpenCVCamera(server.url, width_px=size_px, height_px=size_px, fps=fps)
        cam.open()
        try:
            received, seen, t_first, t_last = 0, set(), math.nan, math.nan
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                frame = cam.wait_latest(timeout_s=0.5)
                if frame is None:
                    continue
                seq = _read_seq(frame.image_rgb)
                if seq in sent and seq not in seen:
                    seen.add(seq)
                    received += 1
                    latencies.append(frame.t_s - sent[seq])
                    t_first = frame.t_s if received == 1 else t_first
                    t_last = frame.t_s
            published = len(sent)
        finally:
            cam.close()
            stop.set()
            pub.join()
    lat_ms = np.asarray(latencies) * 1e3 if latencies else np.asarray([np.nan])
    result = {
        "seconds": seconds,
        "size_px": float(size_px),
        "published": float(published),
        "received": float(received),
        "fps_delivered": (received - 1) / (t_last - t_first) if received > 1 else 0.0,
        "latency_median_ms": float(np.median(lat_ms)),
        "latency_p95_ms": float(np.percentile(lat_ms, 95)),
        "latency_max_ms": float(np.max(lat_ms)),
        "encode_median_ms": float(np.median(encode_s) * 1e3) if encode_s else float("nan"),
        "jpeg_kib_median": float(np.median(jpeg_bytes) / 1024) if jpeg_bytes else float("nan"),
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    bench_stream()


class StreamedCamera:
    """The simulated camera served as MJPEG over HTTP, driven at camera_hz from the fake PX4's loop.

    A flight app opens `url` with OpenCV (firmware_interface.camera.OpenCVCamera), exactly as it opens an IP camera,
    so the flight path has no simulator-only code.
    """

    FAULTS = ("repeat", "tiny")  # from `fault_at_s`: the same frame again and again; 1×1 px frames

    def __init__(self, fake: FakePx4, port: int, noise: str, seed: int, host: str = "127.0.0.1",
                 camera_hz: float = 30.0, fault: str | None = None, fault_at_s: float = math.inf) -> None:
        if fault is not None and fault not in self.FAULTS:
            raise ValueError(f"camera fault must be one of {', '.join(self.FAULTS)}, got {fault!r}")
        self.fault, self.fault_at_s = fault, fault_at_s
        self._held: Any = None

        if not (math.isfinite(camera_hz) and 0.0 < camera_hz <= 1000.0):
            raise ValueError(f"camera rate must be in (0, 1000] Hz, got {camera_hz!r}")
        self.camera = SimCamera(fake.vehicle, seed, noise)
        self.server = MjpegStreamServer(host=host, port=port).start()
        self._fake = fake
        fake.on_tick(self._tick, 1.0 / camera_hz)

    @property
    def url(self) -> str:
        return self.server.url

    def _tick(self, _now_s: float, vehicle: SimVehicle) -> None:
        if self.fault is not None and vehicle.t_s >= self.fault_at_s:  # a camera that lies
            if self.fault == "tiny":
                self.server.publish(np.full((1, 1, 3), 128, np.uint8), vehicle.t_s)
                return
            if self._held is None:
                self._held = self.camera.capture().image_rgb
            self.server.publish(self._held, vehicle.t_s)
            return
        frame = self.camera.capture()
        self.server.publish(frame.image_rgb, vehicle.t_s)

    def close(self) -> None:
        self._fake.remove_on_tick(self._tick)
        self.server.close()


def start_streamed_camera(fake: FakePx4, port: int, noise: str, seed: int) -> StreamedCamera:
    """`uds sitl`'s camera factory: prints the stream URL once it is bound."""
    cam = StreamedCamera(fake, port, noise, seed)
    print(f"uds sitl: camera on {cam.url}", flush=True)
    return cam
