"""Hostile input at the program's edges: the flight config, the link URL, the camera source, weight files.

Each table is one class of input. Every bad input is one error line (ConfigError, CameraError,
ModelLoadError) naming the file or the key and quoting at most a short excerpt of the value; through
`uds fly --config` it is exit code 2 with exactly one stderr line and no traceback, before anything
connects to an autopilot. `app.cli.main` runs in-process where it can; a subprocess only where a
regression would hang (a FIFO) or where the output of the C libraries is what is measured (the camera).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.cli import main
from app.core.files import UserFileError, excerpt, read_user_file
from app.flight.assemble import make_selector
from app.flight.config import ConfigError, FlyConfig, check_link_url, load_config, parse_config, with_overrides
from firmware_interface.camera import MAX_DEVICE_INDEX, CameraError, CameraSourceConfig, classify_source, open_camera
from models.runtime.perception import PerceptionLoadError, load_perception
from models.runtime.switcher import load_switcher
from models.runtime.version import ModelLoadError

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "models" / "weights"
MB4 = 4 << 20
MAX_MESSAGE_CHARS = 400  # a path, a key, an excerpt of at most ~60 characters and the explanation


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert text and "\n" not in text, f"not one line: {text[:300]!r}"
    assert len(text) <= MAX_MESSAGE_CHARS, f"{len(text)} characters: {text[:300]!r}…"
    return text


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_fifo(path: Path) -> Path:
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this platform")
    os.mkfifo(path)
    return path


# ---------------------------------------------------------------------------- the config file itself

CONFIG_FILES: list[tuple[str, Callable[[Path], Path], str]] = [  # (case, make the file, words in the error)
    ("arrays 1000 deep (2 KB)", lambda d: _text(d, "a = " + "[" * 1000 + "]" * 1000), "nested too deeply"),
    ("inline tables 1000 deep", lambda d: _text(d, "a = " + "{b = " * 1000 + "1" + "}" * 1000),
     "nested too deeply"),
    ("dotted keys 5000 deep", lambda d: _text(d, "a." * 5000 + "b = 1"), "nested more than 16 levels"),
    ("table header 5000 deep", lambda d: _text(d, "[" + "a." * 5000 + "b]"), "nested more than 16 levels"),
    ("arrays 20 deep", lambda d: _text(d, "[safety.geofence]\nnorth_m = " + "[" * 20 + "]" * 20),
     "nested more than 16 levels"),
    ("an integer of 5000 digits", lambda d: _text(d, "[course]\nlaps = 1" + "0" * 5000), "not valid TOML"),
    ("an integer of 400 digits for a float", lambda d: _text(d, "[safety]\nmax_speed_m_s = 1" + "0" * 400),
     "safety.max_speed_m_s: expected a finite number"),
    ("a 4 MB value", lambda d: _text(d, '[link]\nurl = "' + "x" * MB4 + '"'), "larger than 1048576 bytes"),
    ("just over 1 MiB of spaces", lambda d: _text(d, " " * ((1 << 20) + 1)), "larger than 1048576 bytes"),
    ("/dev/zero", lambda d: Path("/dev/zero"), "not a file (a device)"),
    ("a symlink to /dev/zero", lambda d: _link(d / "uds.toml", Path("/dev/zero")), "not a file (a device)"),
    ("a directory", lambda d: d, "not a file (a directory)"),
    ("a FIFO", lambda d: make_fifo(d / "uds.toml"), "not a file (a FIFO)"),
    ("missing", lambda d: d / "nope.toml", "cannot read"),
    ("a NUL byte in the name", lambda d: Path(str(d / "a\0b.toml")), "cannot read"),
    ("not UTF-8", lambda d: _bytes(d, b"\xff\xfe[link]"), "not valid TOML"),
]


def _text(d: Path, text: str) -> Path:
    return _bytes(d, text.encode())


def _bytes(d: Path, data: bytes) -> Path:
    (d / "uds.toml").write_bytes(data)
    return d / "uds.toml"


def _link(path: Path, target: Path) -> Path:
    path.symlink_to(target)
    return path


@pytest.mark.parametrize("case, make, words", CONFIG_FILES, ids=[c[0] for c in CONFIG_FILES])
def test_config_files(tmp_path: Path, case: str, make: Callable[[Path], Path], words: str) -> None:
    path = make(tmp_path)
    with pytest.raises(ConfigError) as info:
        load_config(path)  # a FIFO is refused before it is opened: this returns at once
    msg = one_line(info.value)
    assert words in msg and str(path).split("\0")[0] in msg, msg


def test_a_config_just_under_the_cap_loads(tmp_path: Path) -> None:
    text = '[link]\nurl = "udpin://127.0.0.1:14540"\n'
    path = _text(tmp_path, text + "#" * ((1 << 20) - len(text) - 1) + "\n")
    assert load_config(path).link.url == "udpin://127.0.0.1:14540"


# ---------------------------------------------------------------------------- values quoted in messages

HUGE = "x" * MB4
DEEP: dict[str, Any] = {}
_node = DEEP
for _ in range(5000):  # a dict 5000 levels deep, as dotted keys make it (its repr would recurse)
    _node["a"] = {}
    _node = _node["a"]

LONG_VALUES = [  # (case, parsed document, key named)
    ("4 MB link.url", {"link": {"url": HUGE}}, "link.url"),
    ("4 MB string for a number", {"camera": {"fps": HUGE}}, "camera.fps"),
    ("4 MB string for a boolean", {"planner": {"use_filter": HUGE}}, "planner.use_filter"),
    ("4 MB planner name", {"planner": {"name": HUGE}}, "planner.name"),
    ("4 MB mission start", {"mission": {"start": HUGE}}, "mission.start"),
    ("4 MB string for a table", {"safety": HUGE}, "safety"),
    ("4 MB unknown key", {"link": {HUGE: 1}}, "unknown key"),
    ("a million numbers for a pair", {"safety": {"geofence": {"north_m": [1.0] * 1_000_000}}},
     "safety.geofence.north_m"),
    ("a list of 4 MB strings for a string", {"camera": {"source": [HUGE] * 4}}, "camera.source"),
    ("a dict 5000 deep for a string", {"link": {"url": DEEP}}, "link.url"),
    ("an integer of 5000 digits for a number", {"safety": {"max_speed_m_s": 10**5000}}, "safety.max_speed_m_s"),
    ("an integer of 400 digits in a pair", {"safety": {"geofence": {"north_m": [0, 10**400]}}},
     "safety.geofence.north_m"),
    ("an integer of 400 digits for an integer", {"course": {"laps": 10**400}}, "course.laps"),
]


@pytest.mark.parametrize("case, data, key", LONG_VALUES, ids=[c[0] for c in LONG_VALUES])
def test_long_values_are_quoted_as_an_excerpt(case: str, data: dict[str, Any], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    assert key in one_line(info.value)


def test_a_long_value_in_a_file_is_quoted_as_an_excerpt(tmp_path: Path) -> None:
    path = _text(tmp_path, '[planner]\nname = "' + "y" * 900_000 + '"\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = one_line(info.value)
    assert str(path) in msg and "planner.name" in msg and "…" in msg


EXCERPTS = [  # (value, what the excerpt starts with)
    ("x" * MB4, "'xxxx"),
    (b"\xff" * MB4, "b'\\xff"),
    (10**5000, "<int>"),
    (DEEP, "<dict>"),
    ([1.0] * 1_000_000, "[1.0, 1.0"),
]


@pytest.mark.parametrize("value, start", EXCERPTS, ids=["str", "bytes", "huge int", "deep dict", "long list"])
def test_excerpt_is_short_and_never_fails(value: Any, start: str) -> None:
    text = excerpt(value)
    assert text.startswith(start) and len(text) <= 61, text


# ---------------------------------------------------------------------------- the link URL

BAD_LINKS = [  # (case, URL, words in the error)
    ("udp:// is deprecated", "udp://:14540", "use udpin://HOST:PORT (listen) or udpout://HOST:PORT"),
    ("udp:// with a host", "udp://127.0.0.1:14540", "deprecated"),
    ("tcp:// is deprecated", "tcp://127.0.0.1:5760", "use tcpin://HOST:PORT"),
    ("no host", "udpin://:14540", "HOST required"),
    ("no port", "udpin://127.0.0.1", "not a MAVSDK connection URL"),
    ("port 0", "udpin://127.0.0.1:0", "out of range 1..65535"),
    ("port 70000", "udpout://127.0.0.1:70000", "out of range 1..65535"),
    ("port not a number", "tcpout://127.0.0.1:http", "not a MAVSDK connection URL"),
    ("port 1e3", "udpin://127.0.0.1:1e3", "not a MAVSDK connection URL"),
    ("sending to 0.0.0.0", "udpout://0.0.0.0:14540", "not 0.0.0.0"),
    ("unknown scheme", "http://127.0.0.1:14540", "not a MAVSDK connection URL"),
    ("no scheme", "127.0.0.1:14540", "not a MAVSDK connection URL"),
    ("trailing space", "udpin://127.0.0.1:14540 ", "not a MAVSDK connection URL"),
    ("trailing newline", "udpin://127.0.0.1:14540\n", "not a MAVSDK connection URL"),
    ("serial baud 0", "serial:///dev/ttyTHS1:0", "baud rate must be a positive integer"),
    ("serial baud text", "serial:///dev/ttyTHS1:fast", "not a MAVSDK connection URL"),
    ("serial baud negative", "serial:///dev/ttyTHS1:-9600", "not a MAVSDK connection URL"),
    ("serial outside /dev", "serial:///tmp/tty:57600", "not a MAVSDK connection URL"),
    ("serial, Windows port", "serial://COM3:57600", "not a MAVSDK connection URL"),
    ("empty", "", "empty"),
    ("4 MB", "udpin://" + "x" * MB4, "not a MAVSDK connection URL"),
]
GOOD_LINKS = [
    "udpin://0.0.0.0:14540", "udpin://127.0.0.1:14540", "udpout://127.0.0.1:14540", "udpout://localhost:14550",
    "tcpin://0.0.0.0:5760", "tcpout://192.168.1.10:5760", "serial:///dev/ttyTHS1:921600", "serial:///dev/ttyACM0",
    "serial:///dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange_0-if00:57600", "serial_flowcontrol:///dev/ttyUSB0:57600",
    "udpin://127.0.0.1:1", "udpout://127.0.0.1:65535",
]


@pytest.mark.parametrize("case, url, words", BAD_LINKS, ids=[c[0] for c in BAD_LINKS])
def test_bad_link_urls_are_config_errors(tmp_path: Path, case: str, url: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config({"link": {"url": url}})
    msg = one_line(info.value)
    assert msg.startswith("link.url: ") and words in msg, msg
    with pytest.raises(ConfigError) as info:
        with_overrides(FlyConfig(), link=url)
    msg = one_line(info.value)
    assert msg.startswith("--link: ") and words in msg, msg


@pytest.mark.parametrize("url", GOOD_LINKS)
def test_good_link_urls_pass(url: str) -> None:
    check_link_url(url)
    assert parse_config({"link": {"url": url}}).link.url == url
    assert with_overrides(FlyConfig(), link=url).link.url == url


def test_the_urls_the_project_uses_pass() -> None:
    """The shipped configs, the default, and the URLs the simulator hands the flight program."""
    for name in ("uds.toml", "uds-sitl.toml"):
        check_link_url(load_config(ROOT / "systemd" / name).link.url)
    check_link_url(FlyConfig().link.url)
    from sim_bridge.px4.fake_px4 import FakePx4
    from sim_bridge.world.tracks import paper_track
    from sim_bridge.world.vehicle import SimVehicle

    for url in ("udpin://127.0.0.1:0", f"udpout://127.0.0.1:{free_udp_port()}"):
        fake = FakePx4(SimVehicle(paper_track()), url).open()
        try:
            check_link_url(fake.client_url)
        finally:
            fake.close()


# ---------------------------------------------------------------------------- the camera source

BAD_CAMERA_INDICES: list[str | int] = ["99999999999999999999", "1" + "0" * 4000, str(MAX_DEVICE_INDEX + 1),
                                       "2147483648", 2**70, -1, MAX_DEVICE_INDEX + 1]


@pytest.mark.parametrize("source", BAD_CAMERA_INDICES, ids=["20 digits", "4001 digits", "1024", "2**31", "int 2**70",
                                                            "int -1", "int 1024"])
def test_camera_index_out_of_range(source: str | int) -> None:
    with pytest.raises(CameraError) as info:
        open_camera(CameraSourceConfig(source=source))  # type: ignore[arg-type]
    assert f"0..{MAX_DEVICE_INDEX}" in one_line(info.value)


def test_camera_indices_in_range_still_classify() -> None:
    assert classify_source("0") == ("device", 0)
    assert classify_source(str(MAX_DEVICE_INDEX)) == ("device", MAX_DEVICE_INDEX)
    assert classify_source(" 3 ") == ("device", 3)


CHATTER_SCRIPT = textwrap.dedent('''
    import socket, sys, threading, time
    import cv2, numpy as np
    from firmware_interface.camera import CameraError, OpenCVCamera

    kind, arg = sys.argv[1], sys.argv[2]
    rng = np.random.default_rng(2)

    def garbage_jpegs(n):
        out = []
        for _ in range(n):
            ok, jpg = cv2.imencode(".jpg", rng.integers(0, 255, (120, 160, 3), np.uint8))
            j = bytearray(jpg.tobytes())
            for i in range(700, len(j) - 10, 97):
                j[i] = int(rng.integers(0, 256))
            out.append(bytes(j))
        return out

    if kind == "stream":  # an MJPEG-over-HTTP camera whose every frame is damaged
        frames = garbage_jpegs(30)
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        def serve(conn):
            try:
                conn.recv(4096)
                conn.sendall(b"HTTP/1.0 200 OK\\r\\nContent-Type: multipart/x-mixed-replace; boundary=f\\r\\n\\r\\n")
                k = 0
                while True:
                    f = frames[k % len(frames)]
                    k += 1
                    conn.sendall(b"--f\\r\\nContent-Type: image/jpeg\\r\\nContent-Length: %d\\r\\n\\r\\n" % len(f)
                                 + f + b"\\r\\n")
                    time.sleep(1 / 30)
            except OSError:
                pass
        def accept():
            while True:
                c, _ = srv.accept()
                threading.Thread(target=serve, args=(c,), daemon=True).start()
        threading.Thread(target=accept, daemon=True).start()
        source = f"http://127.0.0.1:{srv.getsockname()[1]}/stream.mjpg"
    else:
        if kind == "mjpeg":
            open(arg, "wb").write(b"".join(garbage_jpegs(200)))
        else:
            open(arg, "wb").write(rng.integers(0, 256, 200_000, np.uint8).tobytes())
        source = arg
    cam = OpenCVCamera(source, realtime=False)
    try:
        cam.open()
    except CameraError as exc:
        print(f"camera error: {exc}", file=sys.stderr)
        sys.exit(0)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 3.0:
        if cam.wait_latest(0.5) is not None:
            n += 1
        elif cam.ended:
            break
    cam.close()
    print(f"frames {n}")
''')

CHATTER = [  # (case, kind, file name): before the fix each printed dozens to hundreds of FFmpeg lines
    ("damaged MJPEG over HTTP", "stream", ""),
    ("damaged MJPEG file", "mjpeg", "garbage.mjpeg"),
    ("random bytes named .mp4", "random", "garbage.mp4"),
]


@pytest.mark.slow
@pytest.mark.parametrize("case, kind, name", CHATTER, ids=[c[0] for c in CHATTER])
def test_a_camera_fault_is_not_a_flood(tmp_path: Path, case: str, kind: str, name: str) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENCV_FFMPEG_LOGLEVEL", "OPENCV_LOG_LEVEL",
                                                            "OPENCV_FFMPEG_DEBUG")}
    proc = subprocess.run([sys.executable, "-c", CHATTER_SCRIPT, kind, str(tmp_path / name)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stderr.splitlines() + proc.stdout.splitlines()[:-1]  # the last stdout line: the frame count
    chatter = [line for line in lines if not line.startswith("camera error: ")]  # UDS's own line, if any
    assert len(lines) <= 1 and not chatter, f"{len(lines)} lines, chatter: {chatter[:5]}"


# ---------------------------------------------------------------------------- the switcher file


def _npy(shape: tuple[int, ...], descr: str = "<f8", data: bytes = b"\0" * 64, version: tuple[int, int] = (1, 0),
         ) -> bytes:
    buf = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(buf, header)
    else:
        np.lib.format.write_array_header_2_0(buf, header)
    return buf.getvalue() + data


def _shipped_members() -> dict[str, bytes]:
    with zipfile.ZipFile(WEIGHTS / "switcher.npz") as zf:
        return {info.filename: zf.read(info) for info in zf.infolist()}


def _npz_with(path: Path, replace: dict[str, bytes], compress: bool = False) -> Path:
    members = {**_shipped_members(), **replace}
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def _npz_huge_member(path: Path) -> Path:  # a real array of 2 M float64: 16 MB inflated, a few KB in the zip
    return _npz_with(path, {"w0.npy": _npy((64, 17), data=b"\0" * (16 << 20))}, compress=True)


def _npz_many_members(path: Path) -> Path:
    return _npz_with(path, {f"x{k}.npy": _npy((1,), data=b"\0" * 8) for k in range(100)})


SWITCHER_HEADERS: list[tuple[str, Callable[[Path], Path], str]] = [  # (case, make, words in the error)
    ("w0 claims 10**12 elements", lambda p: _npz_with(p, {"w0.npy": _npy((10**12,))}), "'w0' claims shape"),
    ("w1 claims 2**31 × 2**31", lambda p: _npz_with(p, {"w1.npy": _npy((2**31, 2**31))}), "'w1' claims shape"),
    ("b2 claims more than its bytes", lambda p: _npz_with(p, {"b2.npy": _npy((5000,))}), "bytes hold"),
    ("feature_mean claims 10**9", lambda p: _npz_with(p, {"feature_mean.npy": _npy((10**9,), "<f4")}),
     "'feature_mean' claims shape"),
    ("meta_json claims 10**10 bytes", lambda p: _npz_with(p, {"meta_json.npy": _npy((10**10,), "|u1")}),
     "'meta_json' claims shape"),
    ("version 2 header claims 10**12", lambda p: _npz_with(p, {"w0.npy": _npy((10**12,), version=(2, 0))}),
     "'w0' claims shape"),
    ("object dtype", lambda p: _npz_with(p, {"w0.npy": _npy((4,), "|O")}), "not a number type"),
    ("string dtype", lambda p: _npz_with(p, {"w0.npy": _npy((4,), "<U8")}), "not a number type"),
    ("16 MB inflated member", _npz_huge_member, "bytes, more than"),
    ("100 members", _npz_many_members, "members"),
    ("a bad .npy magic", lambda p: _npz_with(p, {"w0.npy": b"\x93NUMPY\x09\x00junk"}), "corrupt"),
]


@pytest.mark.parametrize("case, make, words", SWITCHER_HEADERS, ids=[c[0] for c in SWITCHER_HEADERS])
def test_switcher_headers_are_checked_before_allocating(tmp_path: Path, case: str, make: Callable[[Path], Path],
                                                        words: str) -> None:
    path = make(tmp_path / "switcher.npz")
    with pytest.raises(ModelLoadError) as info:
        load_switcher(path)
    msg = one_line(info.value)
    assert str(path) in msg and words in msg, msg


def _rule_npz(path: Path, rule: Any) -> Path:
    with np.load(WEIGHTS / "switcher.npz", allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    meta = json.loads(bytes(arrays["meta_json"]).decode())
    if rule is None:
        meta.pop("threshold", None)
    else:
        meta["threshold"] = rule
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    with path.open("wb") as fh:
        np.savez(fh, **arrays)
    return path


GOOD_STRATEGIES = ["min-vel", "min-jerk", "safe"]
THRESHOLD_RULES = [  # (case, rule, words in the error)
    ("strategies missing", {"thresholds": [0.01, 0.1]}, "without strategies"),
    ("thresholds missing", {"strategies": GOOD_STRATEGIES}, "without thresholds"),
    ("empty rule", {}, "without thresholds"),
    ("thresholds a string", {"thresholds": "12", "strategies": GOOD_STRATEGIES}, "threshold.thresholds"),
    ("thresholds booleans", {"thresholds": [False, True], "strategies": GOOD_STRATEGIES}, "threshold.thresholds"),
    ("three thresholds", {"thresholds": [0.1, 0.2, 0.3], "strategies": GOOD_STRATEGIES}, "threshold.thresholds"),
    ("thresholds decreasing", {"thresholds": [0.2, 0.1], "strategies": GOOD_STRATEGIES}, "t1 <= t2"),
    ("threshold 1e400 (inf)", {"thresholds": [0.1, 1e400], "strategies": GOOD_STRATEGIES}, "finite"),
    ("threshold a 400-digit integer", {"thresholds": [0, 10**400], "strategies": GOOD_STRATEGIES}, "finite"),
    ("two strategies", {"thresholds": [0.01, 0.1], "strategies": GOOD_STRATEGIES[:2]}, "threshold.strategies"),
    ("strategy numbers", {"thresholds": [0.01, 0.1], "strategies": [0, 1, 2]}, "threshold.strategies"),
    ("strategies a string", {"thresholds": [0.01, 0.1], "strategies": "min-vel"}, "threshold.strategies"),
    ("rule a list", [0.01, 0.1], "threshold rule is not an object"),
]


@pytest.mark.parametrize("case, rule, words", THRESHOLD_RULES, ids=[c[0] for c in THRESHOLD_RULES])
def test_threshold_rules(tmp_path: Path, case: str, rule: Any, words: str) -> None:
    path = _rule_npz(tmp_path / "switcher.npz", rule)
    for load in (load_switcher, lambda p: make_selector("threshold", p)):
        with pytest.raises(ModelLoadError) as info:
            load(path)
        msg = one_line(info.value)
        assert str(path) in msg and words in msg, msg


def test_a_whole_threshold_rule_comes_back_checked(tmp_path: Path) -> None:
    _, ckpt = load_switcher(_rule_npz(tmp_path / "switcher.npz", {"thresholds": [0, 1], "strategies": GOOD_STRATEGIES,
                                                                 "val_mean_cost": 2.0}))
    assert ckpt["threshold"] == {"thresholds": [0.0, 1.0], "strategies": GOOD_STRATEGIES, "val_mean_cost": 2.0}
    assert make_selector("threshold", tmp_path / "switcher.npz").select(np.zeros(17), None)[0].value == "min-vel"
    _, ckpt = load_switcher(_rule_npz(tmp_path / "none.npz", None))
    assert "threshold" not in ckpt
    _, shipped = load_switcher(WEIGHTS / "switcher.npz")
    assert len(shipped["threshold"]["strategies"]) == 3


# ---------------------------------------------------------------------------- weight files that are not files


def _weights_dir(tmp_path: Path) -> Path:
    d = tmp_path / "w"
    d.mkdir()
    for name in ("dronet.onnx", "covnet.onnx", "switcher.npz"):
        shutil.copy(WEIGHTS / name, d / name)
    return d


def _replace(name: str, how: str) -> Callable[[Path], None]:
    def make(d: Path) -> None:
        p = d / name
        p.unlink()
        if how == "fifo":
            make_fifo(p)
        elif how == "dev-zero":
            p.symlink_to("/dev/zero")
        else:  # a sparse file past the 64 MiB cap: no disk used
            with p.open("wb") as fh:
                fh.truncate(65 << 20)
    return make


WEIGHT_FILES = [  # (case, change to a copy of the shipped weights, file named, words)
    ("DroNet a FIFO", _replace("dronet.onnx", "fifo"), "dronet.onnx", "not a file (a FIFO)"),
    ("CovNet /dev/zero", _replace("covnet.onnx", "dev-zero"), "covnet.onnx", "not a file (a device)"),
    ("DroNet of 65 MiB", _replace("dronet.onnx", "huge"), "dronet.onnx", "larger than"),
    ("switcher a FIFO", _replace("switcher.npz", "fifo"), "switcher.npz", "not a file (a FIFO)"),
    ("switcher /dev/zero", _replace("switcher.npz", "dev-zero"), "switcher.npz", "not a file (a device)"),
    ("switcher of 65 MiB", _replace("switcher.npz", "huge"), "switcher.npz", "larger than"),
]


@pytest.mark.parametrize("case, change, name, words", WEIGHT_FILES, ids=[c[0] for c in WEIGHT_FILES])
def test_weight_files_that_are_not_files(tmp_path: Path, case: str, change: Callable[[Path], None], name: str,
                                         words: str) -> None:
    d = _weights_dir(tmp_path)
    change(d)
    with pytest.raises(ModelLoadError) as info:
        if name == "switcher.npz":
            load_switcher(d / name)
        else:
            load_perception("onnx", weights_dir=d)
    assert isinstance(info.value, PerceptionLoadError) == (name != "switcher.npz")
    msg = one_line(info.value)
    assert str(d / name) in msg and words in msg, msg


def test_torch_checkpoints_get_the_same_checks(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    d = tmp_path / "w"
    d.mkdir()
    for name in ("dronet.pt", "covnet.pt"):
        shutil.copy(WEIGHTS / name, d / name)
    (d / "covnet.pt").unlink()
    (d / "covnet.pt").symlink_to("/dev/zero")
    with pytest.raises(PerceptionLoadError) as info:
        load_perception("torch", weights_dir=d)
    assert "not a file (a device)" in one_line(info.value)


READ_USER_FILE = [  # the shared reader: (case, make, words)
    ("a FIFO", lambda d: make_fifo(d / "f"), "not a file (a FIFO)"),
    ("/dev/zero", lambda d: Path("/dev/zero"), "not a file (a device)"),
    ("a directory", lambda d: d, "not a file (a directory)"),
    ("over the cap", lambda d: _bytes(d, b"x" * 1025), "larger than 1024 bytes"),
    ("a 5000-character name", lambda d: d / ("x" * 5000), "cannot read"),
]


@pytest.mark.parametrize("case, make, words", READ_USER_FILE, ids=[c[0] for c in READ_USER_FILE])
def test_read_user_file(tmp_path: Path, case: str, make: Callable[[Path], Path], words: str) -> None:
    with pytest.raises(UserFileError) as info:
        read_user_file(make(tmp_path), 1024, "test file")
    assert words in one_line(info.value)
    assert read_user_file(_bytes(tmp_path, b"x" * 1024), 1024, "test file") == b"x" * 1024


# ---------------------------------------------------------------------------- through `uds fly --config`


def _fly_config(d: Path, **tables: dict[str, Any]) -> Path:
    """A config that would fly against a listening loopback port: the bad part fails before connecting."""
    base: dict[str, dict[str, Any]] = {
        "link": {"url": f"udpin://127.0.0.1:{free_udp_port()}", "connect_timeout_s": 1.0},
        "planner": {"name": "min-vel"},
        "camera": {"source": str(d / "no-camera.mp4"), "open_timeout_s": 1.0},
        "log": {"dir": str(d / "logs")},
    }
    for name, table in tables.items():
        base[name] = {**base.get(name, {}), **table}
    lines = []
    for name, table in base.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    return _text(d, "\n".join(lines) + "\n")


def _raw(text: str) -> Callable[[Path], Path]:
    return lambda d: _text(d, text)


FLY_CONFIGS: list[tuple[str, Callable[[Path], Path], list[str], str]] = [  # (case, config, extra args, words)
    ("arrays 1000 deep", _raw("a = " + "[" * 1000 + "]" * 1000), [], "nested too deeply"),
    ("dotted keys 5000 deep", _raw("a." * 5000 + "b = 1"), [], "nested more than 16"),
    ("/dev/zero", lambda d: Path("/dev/zero"), [], "not a file (a device)"),
    ("a 4 MB value", _raw('[link]\nurl = "' + "x" * MB4 + '"'), [], "larger than"),
    ("a 900 KB value", _raw('[planner]\nname = "' + "y" * 900_000 + '"'), [], "planner.name"),
    ("udp:// link", lambda d: _fly_config(d, link={"url": "udp://:14540"}), [], "deprecated"),
    ("link without a port", lambda d: _fly_config(d, link={"url": "udpin://127.0.0.1"}), [], "link.url"),
    ("--link udp://", lambda d: _fly_config(d), ["--link", "udp://127.0.0.1:14540"], "--link"),
    ("--link port 0", lambda d: _fly_config(d), ["--link", "udpout://127.0.0.1:0"], "--link"),
    ("camera index 20 digits", lambda d: _fly_config(d, camera={"source": "99999999999999999999"}), [], "0..1023"),
    ("--camera 99999999999999999999", lambda d: _fly_config(d), ["--camera", "99999999999999999999"], "0..1023"),
    ("switcher claims 10**12 elements",
     lambda d: _fly_config(d, planner={"name": "uds"},
                           models={"switcher": str(_npz_with(d / "s.npz", {"w0.npy": _npy((10**12,))}))}),
     [], "'w0' claims shape"),
    ("threshold rule without strategies",
     lambda d: _fly_config(d, planner={"name": "threshold"},
                           models={"switcher": str(_rule_npz(d / "s.npz", {"thresholds": [0.01, 0.1]}))}),
     [], "without strategies"),
    ("switcher /dev/zero",
     lambda d: _fly_config(d, planner={"name": "uds"}, models={"switcher": str(_link(d / "s.npz", Path("/dev/zero")))}),
     [], "not a file (a device)"),
    ("weights with a 65 MiB DroNet",
     lambda d: _fly_config(d, models={"weights": str(_huge_dronet(d))}), [], "larger than"),
]


def _huge_dronet(d: Path) -> Path:
    w = _weights_dir(d)
    _replace("dronet.onnx", "huge")(w)
    return w


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("case, make, extra, words", FLY_CONFIGS, ids=[c[0] for c in FLY_CONFIGS])
def test_fly_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str,
                                              make: Callable[[Path], Path], extra: list[str], words: str) -> None:
    path = make(tmp_path)
    code, err = run_cli(["fly", "--config", str(path), *extra], capsys)
    assert code == 2, (code, err[:3])
    assert len(err) == 1, err[:5]
    assert len(err[0]) <= MAX_MESSAGE_CHARS + 40 and words in err[0] and "Traceback" not in err[0], err[0][:300]


@pytest.mark.slow
def test_fly_with_a_fifo_config_does_not_hang(tmp_path: Path) -> None:
    fifo = make_fifo(tmp_path / "uds.toml")
    proc = subprocess.run([sys.executable, "-m", "app", "fly", "--config", str(fifo)], cwd=ROOT,
                          capture_output=True, text=True, timeout=20)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-2000:]
    assert "not a file (a FIFO)" in lines[0] and "Traceback" not in proc.stderr
