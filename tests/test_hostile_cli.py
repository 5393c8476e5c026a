"""Hostile command lines: out-of-range, non-finite or malformed values are one stderr line and exit code 2.

Each table is one class of value. `app.cli.main` runs in-process (argparse mistakes exit through
SystemExit(2)); nothing is started before the values are checked, so every case returns at once.
"""

from __future__ import annotations

import io
import math
import shutil
import threading
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from app.cli import main
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import UdpMavClient
from sim_bridge.px4.sitl import run_sitl

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "weights"
SITL = ["sitl", "--mavlink", "udpin://127.0.0.1:0", "--camera-port", "-1"]


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def assert_one_line(argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = run(argv, capsys)
    assert code == 2, (argv, code, err)
    assert len(err) == 1, err
    assert words in err[0] and "Traceback" not in err[0], err[0]


SITL_VALUES = [  # (case, extra arguments, words in the line)
    ("camera port 70000", ["--camera-port", "70000"], "--camera-port"),
    ("camera port -2", ["--camera-port", "-2"], "--camera-port"),
    ("camera port 1e3", ["--camera-port", "1e3"], "--camera-port"),
    ("camera port text", ["--camera-port", "http"], "--camera-port"),
    ("packet loss 150", ["--packet-loss", "150"], "--packet-loss"),
    ("packet loss -1", ["--packet-loss", "-1"], "--packet-loss"),
    ("packet loss NaN", ["--packet-loss", "nan"], "--packet-loss"),
    ("packet loss inf", ["--packet-loss", "inf"], "--packet-loss"),
    ("latency negative", ["--latency-ms", "-5"], "--latency-ms"),
    ("latency NaN", ["--latency-ms", "NaN"], "--latency-ms"),
    ("latency 1e9", ["--latency-ms", "1e9"], "--latency-ms"),
    ("link drop at -1", ["--link-drop-at", "-1"], "--link-drop-at"),
    ("link drop at NaN", ["--link-drop-at", "nan"], "--link-drop-at"),
    ("link drop for NaN s", ["--link-drop-s", "nan"], "--link-drop-s"),
    ("link drop for -5 s", ["--link-drop-s", "-5"], "--link-drop-s"),
    ("freeze at inf", ["--freeze-telemetry-at", "inf"], "--freeze-telemetry-at"),
    ("seed -1", ["--seed", "-1"], "--seed"),
    ("seed 1.5", ["--seed", "1.5"], "--seed"),
    ("seed 2**64", ["--seed", str(2**64)], "--seed"),
    ("noise fog", ["--noise", "fog"], "fog"),
    ("bad URL", ["--mavlink", "udp://:14540"], "udp://"),
    ("URL port 70000", ["--mavlink", "udpin://127.0.0.1:70000"], "70000"),
]


@pytest.mark.parametrize("case, extra, words", SITL_VALUES, ids=[c[0] for c in SITL_VALUES])
def test_sitl_values(capsys: pytest.CaptureFixture[str], case: str, extra: list[str], words: str) -> None:
    assert_one_line(SITL + extra, words, capsys)


BENCH_VALUES = [
    ("seconds 0", ["sim", "--seconds", "0"], "--seconds"),
    ("seconds -1", ["sim", "--seconds", "-1"], "--seconds"),
    ("seconds NaN", ["sim", "--seconds", "nan"], "--seconds"),
    ("seconds inf", ["perception", "--seconds", "inf"], "--seconds"),
    ("seconds 1e9", ["planner", "--seconds", "1e9"], "--seconds"),
    ("flights -1", ["race", "--flights", "-1"], "--flights"),
    ("flights 0", ["race", "--flights", "0"], "--flights"),
    ("flights NaN", ["race", "--flights", "nan"], "--flights"),
    ("jobs 0", ["race", "--jobs", "0"], "--jobs"),
    ("jobs -3", ["race", "--jobs", "-3"], "--jobs"),
    ("seed0 -1", ["race", "--seed0", "-1"], "--seed0"),
    ("unknown planner", ["race", "--flights", "1", "--planners", "min-vel,warp"], "warp"),
    ("unknown benchmark", ["warp"], "warp"),
    ("weights folder without networks", ["race", "--flights", "1", "--weights", "/nonexistent/weights"],
     "/nonexistent/weights"),
    ("weights folder of PyTorch checkpoints only", ["race", "--flights", "1", "--weights",
                                                    str(WEIGHTS / "styles")], "uds export onnx"),
]


@pytest.mark.parametrize("case, extra, words", BENCH_VALUES, ids=[c[0] for c in BENCH_VALUES])
def test_bench_values(capsys: pytest.CaptureFixture[str], case: str, extra: list[str], words: str) -> None:
    assert_one_line(["bench", *extra], words, capsys)


SIM_VALUES = [
    ("seed -1", ["--seed", "-1"], "--seed"),
    ("seed NaN", ["--seed", "nan"], "--seed"),
    ("planner unknown", ["--planner", "warp"], "warp"),
    ("noise unknown", ["--noise", "fog"], "fog"),
    ("track missing", ["--planner", "min-vel", "--track", "/nonexistent/course.json"], "course.json"),
    ("weights folder missing", ["--planner", "min-vel", "--weights", "/nonexistent/w"], "/nonexistent/w/dronet.onnx"),
    ("weights for torch missing", ["--planner", "min-vel", "--perception-backend", "torch", "--weights",
                                   "/nonexistent/w"], "/nonexistent/w/dronet.pt"),
]


@pytest.mark.parametrize("case, extra, words", SIM_VALUES, ids=[c[0] for c in SIM_VALUES])
def test_sim_values(capsys: pytest.CaptureFixture[str], case: str, extra: list[str], words: str) -> None:
    assert_one_line(["sim", "--quiet", *extra], words, capsys)


TRACK_FILES = [  # a number too large for a float, in each format: the line names the key and the file
    ("course.json", '{"name": "t", "gates": [{"position_ned_m": [1e400, 0, -2], "yaw_rad": 0}], '
                    '"start": {"position_ned_m": [0, 0, 0], "yaw_rad": 0}}'),
    ("course.toml", 'name = "t"\nstart = { position_ned_m = [0, 0, 0], yaw_rad = 0 }\n'
                    "[[gates]]\nposition_ned_m = [1e400, 0, -2]\nyaw_rad = 0\n"),
    ("huge.json", '{"name": "t", "gates": [{"position_ned_m": [1' + "0" * 400 + ', 0, -2], "yaw_rad": 0}], '
                  '"start": {"position_ned_m": [0, 0, 0], "yaw_rad": 0}}'),
]


@pytest.mark.parametrize("command", [["sim", "--quiet"], ["sim", "--quiet", "--planner", "min-vel"], SITL])
@pytest.mark.parametrize("name, text", TRACK_FILES, ids=[t[0] for t in TRACK_FILES])
def test_track_file_out_of_range(tmp_path: Path, capsys: pytest.CaptureFixture[str], command: list[str],
                                 name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    code, err = run([*command, "--track", str(path)], capsys)
    assert code == 2 and len(err) == 1, err
    assert str(path) in err[0] and "gates[0].position_ned_m[0]" in err[0]


def test_weights_dir_without_a_switcher(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("dronet.onnx", "covnet.onnx"):
        shutil.copy(WEIGHTS / name, tmp_path / name)
    assert_one_line(["sim", "--quiet", "--planner", "uds", "--weights", str(tmp_path)],
                    str(tmp_path / "switcher.npz"), capsys)


def test_weights_dir_with_nan_weights(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    shutil.copy(WEIGHTS / "dronet.onnx", tmp_path / "dronet.onnx")
    shutil.copy(WEIGHTS / "covnet.onnx", tmp_path / "covnet.onnx")
    with np.load(WEIGHTS / "switcher.npz", allow_pickle=False) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["w1"] = np.full_like(arrays["w1"], np.nan)
    with (tmp_path / "switcher.npz").open("wb") as fh:
        np.savez(fh, **arrays)
    assert_one_line(["sim", "--quiet", "--planner", "uds", "--weights", str(tmp_path)], "non-finite", capsys)


# ---------------------------------------------------------------------------- run_sitl, the entry behind `uds sitl`

RUN_SITL_VALUES = [
    ("camera port 70000", {"camera_port": 70000}, "camera port"),
    ("camera port -5", {"camera_port": -5}, "camera port"),
    ("camera port a float", {"camera_port": 8554.5}, "camera port"),
    ("seed negative", {"seed": -3}, "seed"),
    ("noise unknown", {"noise": "fog"}, "fog"),
]


@pytest.mark.parametrize("case, kwargs, words", RUN_SITL_VALUES, ids=[c[0] for c in RUN_SITL_VALUES])
def test_run_sitl_values(case: str, kwargs: dict[str, object], words: str) -> None:
    err = io.StringIO()
    code = run_sitl(mavlink_url="udpin://127.0.0.1:0", out=io.StringIO(), err=err, **kwargs)  # type: ignore[arg-type]
    lines = err.getvalue().strip().splitlines()
    assert code == 2 and len(lines) == 1 and words in lines[0], lines


def test_sitl_survives_a_nan_command() -> None:
    """One COMMAND_LONG with NaN parameters used to end `uds sitl`; now it is DENIED and the loop goes on."""
    ready = threading.Event()
    stop = threading.Event()
    box: dict[str, object] = {}

    def on_ready(fake: FakePx4) -> None:
        box["fake"] = fake
        ready.set()

    out, err = io.StringIO(), io.StringIO()
    thread = threading.Thread(target=lambda: box.setdefault("code", run_sitl(
        mavlink_url="udpin://127.0.0.1:0", ready_callback=on_ready, stop_event=stop, out=out, err=err)))
    thread.start()
    try:
        assert ready.wait(10.0)
        fake = box["fake"]
        assert isinstance(fake, FakePx4)
        client = UdpMavClient(("127.0.0.1", fake.bound_port))
        try:
            for params in ([math.nan] * 7, [1.0, math.nan, math.inf], [math.inf] * 7):
                ack = client.command(mavlink2.MAV_CMD_DO_SET_MODE, *params)
                assert ack is not None and ack.result == mavlink2.MAV_RESULT_DENIED
            ack = client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0)
            assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        finally:
            client.close()
    finally:
        stop.set()
        thread.join(10.0)
    assert box.get("code") == 0, err.getvalue()
    assert "error" not in err.getvalue()
