"""Flight safety, one table per class of fault: stale data, signals, a log that cannot be written, a task that
dies, PX4's own failsafe settings, fences that cannot hold, a vehicle that stays armed on the ground.

Every flight is the whole stack in real time (the asyncio shell, MAVSDK over loopback UDP against the fake
PX4, the camera as MJPEG over HTTP, the shipped networks) on the two-gate course. Each checks, on the fake
PX4's side, the vehicle's final mode and armed state, that the program ended, and its exit code; and that
no stale setpoint was flown in OFFBOARD.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from test_fly_e2e import free_port

from app.flight.assemble import make_selector
from app.flight.config import parse_config
from app.flight.flight_log import read_log
from models.runtime.perception import Perception, load_perception
from sim_bridge.bench.link_audit import SEED, TWO_GATES, ModeProbe, audit_config, offboard_problems
from sim_bridge.flights.mavlink_race import fly_mavlink
from sim_bridge.flights.race import SimResult
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import NO_FAULTS, FaultConfig

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def perception() -> Perception:
    return load_perception("onnx")


def fly(perception: Any, tmp_path: Path, faults: FaultConfig = NO_FAULTS, cfg: Any = None,
        **kw: Any) -> tuple[SimResult, ModeProbe, list[dict[str, Any]]]:
    cfg = cfg or audit_config()
    probe = ModeProbe()
    setup: Callable[[FakePx4], None] | None = kw.pop("on_fake", None)

    def attach(fake: FakePx4) -> None:
        probe.attach(fake)
        if setup is not None:
            setup(fake)

    log = tmp_path / "flight.jsonl"
    result = fly_mavlink(TWO_GATES, cfg, perception, make_selector(cfg.planner.name), SEED, "none", faults,
                         log_path=log, on_fake=attach, on_setpoint=probe.on_setpoint, **kw)
    return result, probe, read_log(log)


def ended_landed_and_safe(result: SimResult, probe: ModeProbe, records: list[dict[str, Any]], ended: str,
                          exit_code: int) -> None:
    assert (result.ended, result.exit_code) == (ended, exit_code), result.extra
    assert not result.extra["armed_at_end"] and result.extra["final_mode"] != "OFFBOARD"
    assert offboard_problems(result, probe) == ()
    assert records[-1]["kind"] == "end" and records[-1]["exit_code"] == exit_code


def never_armed(result: SimResult, probe: ModeProbe) -> None:
    assert result.extra["phase"] == "preflight"
    assert not any(armed for _, _, armed in probe.modes) and probe.first("OFFBOARD") is None


# ---------------------------------------------------------------------------- freshness

# Telemetry freezes 3 s after the fake PX4 starts: in the climb, far from any gate. Frozen later, in the race,
# the 0.5 s it takes to call frozen values stale can carry the drone into a gate's frame before HOLD brakes it
# (how close depends on the machine's timing), and the referee's crash then ends the flight, not the rule.
STALE_DATA = [  # (case, faults, camera fault, how the flight must end)
    ("frozen values", FaultConfig(freeze_telemetry_at_s=3.0), None, "telemetry_stale"),
    ("frozen timestamps", FaultConfig(freeze_telemetry_at_s=3.0, freeze_mode="stamped"), None, "telemetry_stale"),
    ("camera repeats a frame", NO_FAULTS, ("repeat", 5.5), "camera_lost"),
    ("camera sends 1x1 frames", NO_FAULTS, ("tiny", 5.5), "camera_lost"),
]


@pytest.mark.parametrize(("case", "faults", "camera_fault", "ended"), STALE_DATA, ids=[c[0] for c in STALE_DATA])
def test_stale_data_holds_then_lands(perception: Perception, tmp_path: Path, case: str, faults: FaultConfig,
                                     camera_fault: tuple[str, float] | None, ended: str) -> None:
    result, probe, records = fly(perception, tmp_path, faults, camera_fault=camera_fault)
    ended_landed_and_safe(result, probe, records, ended, 3)
    assert any(r["kind"] == "safety" and r["event"] in ("telemetry_stale", "frame_rejected") for r in records)


def test_a_slow_link_is_refused_before_arming(perception: Perception, tmp_path: Path) -> None:
    result, probe, records = fly(perception, tmp_path, FaultConfig(latency_ms=400.0))
    assert result.exit_code == 3 and "latency" in result.extra["detail"]
    never_armed(result, probe)
    pre = next(r for r in records if r["kind"] == "preflight")
    assert 0.7 < pre["link_rtt_s"] < 1.5  # 400 ms each way, measured with TIMESYNC


# ---------------------------------------------------------------------------- signals

def _kill_at(delay_s: float, *signals: signal.Signals) -> threading.Timer:
    def send() -> None:
        for sig in signals:
            os.kill(os.getpid(), sig)

    timer = threading.Timer(delay_s, send)
    timer.start()
    return timer


SIGNALS = [  # (case, signals sent 6 s in, start trigger, ending, exit code)
    ("SIGHUP stops like SIGTERM", (signal.SIGHUP,), "immediately", "shutdown", 0),
    ("SIGUSR1, SIGUSR2 and SIGTSTP are ignored", (signal.SIGUSR1, signal.SIGUSR2, signal.SIGTSTP), "immediately",
     "course_done", 0),
    ("a second SIGUSR1 after it started the flight is ignored", (signal.SIGUSR1,), "sigusr1", "course_done", 0),
]


@pytest.mark.parametrize(("case", "sigs", "start", "ended", "code"), SIGNALS, ids=[c[0] for c in SIGNALS])
def test_signals_never_kill_the_flight(perception: Perception, tmp_path: Path, case: str,
                                       sigs: tuple[signal.Signals, ...], start: str, ended: str, code: int) -> None:
    timers = [_kill_at(6.0, *sigs)]
    if start == "sigusr1":
        timers.append(_kill_at(1.0, signal.SIGUSR1))  # the start trigger
    try:
        result, probe, records = fly(perception, tmp_path, cfg=audit_config(start=start))
    finally:
        for t in timers:
            t.cancel()
    ended_landed_and_safe(result, probe, records, ended, code)
    names = {r.get("signal") for r in records if r["kind"] == "safety" and r["event"].startswith("signal")}
    assert {s.name for s in sigs} <= names


def _video(path: Path) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, (200, 200))
    rng = np.random.default_rng(0)
    for _ in range(30):
        writer.write(rng.integers(0, 255, (200, 200, 3), np.uint8))
    writer.release()
    return path


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT], ids=lambda s: s.name)
def test_a_stop_signal_while_connecting_ends_within_a_second(tmp_path: Path, sig: signal.Signals) -> None:
    cfg = tmp_path / "fly.toml"
    cfg.write_text(f"""
[link]
url = "udpin://127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
connect_timeout_s = 60.0
[camera]
source = "{_video(tmp_path / 'clip.avi')}"
[course]
track = "paper"
[log]
dir = "logs"
""")
    proc = subprocess.Popen([sys.executable, "-m", "app", "fly", "--config", str(cfg)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:  # waiting for a heartbeat now
            logs = list((tmp_path / "logs").glob("flight-*.jsonl"))
            if logs and any(r["kind"] == "start" for r in read_log(logs[0])):
                break
            time.sleep(0.05)
        time.sleep(0.3)
        sent = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=10.0)
        took = time.monotonic() - sent
    finally:
        proc.kill()
        _, err = proc.communicate()
    assert proc.returncode == 0, err[-1000:]
    assert took < 1.0, f"{took:.2f} s"
    end = read_log(next((tmp_path / "logs").glob("flight-*.jsonl")))[-1]
    assert end["kind"] == "end" and end["reason"] == "shutdown"


# ---------------------------------------------------------------------------- a log that cannot be written

def test_a_full_disk_holds_lands_and_exits(perception: Perception, tmp_path: Path,
                                           capfd: pytest.CaptureFixture[str]) -> None:
    # A file-size limit stands in for the full disk: the kernel refuses to grow the log past it (EFBIG; Python
    # ignores SIGXFSZ). The limit binds this test process only while the flight runs.
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    limit = 60_000
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        result, probe, records = fly(perception, tmp_path)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    err = capfd.readouterr().err
    assert "flight log cannot be written" in err
    assert (tmp_path / "flight.jsonl").stat().st_size <= limit
    assert result.ended == "log_failed" and result.exit_code == 3
    assert not result.extra["armed_at_end"] and result.extra["final_mode"] != "OFFBOARD"
    assert offboard_problems(result, probe) == ()
    assert '"kind":"end"' in err  # the ending still reaches stderr


# ---------------------------------------------------------------------------- a task or thread that dies

class RaiseAt:
    """Real perception that raises at its `at`-th call (a bug in inference)."""

    def __init__(self, inner: Perception, at: int) -> None:
        self.inner, self.at, self.calls = inner, at, 0

    def step(self, image: Any) -> Any:
        self.calls += 1
        if self.calls == self.at:
            raise RuntimeError("inference blew up")
        return self.inner.step(image)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _broken_control(at: int) -> Callable[[Any], None]:
    def patch(core: Any) -> None:
        inner, calls = core.control, [0]

        def control(*args: Any, **kw: Any) -> Any:
            calls[0] += 1
            if calls[0] >= at:
                raise RuntimeError("control blew up")
            return inner(*args, **kw)

        core.control = control

    return patch


def test_a_perception_task_that_dies_holds_and_lands(perception: Perception, tmp_path: Path) -> None:
    result, probe, records = fly(RaiseAt(perception, at=20), tmp_path)
    ended_landed_and_safe(result, probe, records, "internal_fault", 3)
    assert any(r["kind"] == "safety" and r["event"] == "internal_fault" and "inference blew up" in r["detail"]
               for r in records)


def test_a_streamer_that_dies_hands_over_to_the_emergency_landing(perception: Perception, tmp_path: Path) -> None:
    result, probe, records = fly(perception, tmp_path, on_core=_broken_control(at=300))  # ~6 s in, at 50 Hz
    ended_landed_and_safe(result, probe, records, "internal_fault", 3)
    phases = [r["to"] for r in records if r["kind"] == "mission"]
    assert phases[-3:] == ["hold", "landing", "landed"]


# ---------------------------------------------------------------------------- PX4's own failsafe settings

PX4_SETTINGS = [  # (case, parameter, value, words in the refusal)
    ("offboard-loss timeout 60 s", "COM_OF_LOSS_T", 60.0, "COM_OF_LOSS_T = 60"),
    ("offboard-loss timeout 0", "COM_OF_LOSS_T", 0.0, "COM_OF_LOSS_T = 0"),
    ("offboard-loss action Terminate", "COM_OBL_RC_ACT", 6, "Terminate"),
    ("offboard-loss action Return", "COM_OBL_RC_ACT", 3, "Return"),
]


@pytest.mark.parametrize(("case", "name", "value", "words"), PX4_SETTINGS, ids=[c[0] for c in PX4_SETTINGS])
def test_px4_failsafe_settings_are_checked_before_arming(perception: Perception, tmp_path: Path, case: str,
                                                         name: str, value: float, words: str) -> None:
    result, probe, _ = fly(perception, tmp_path, on_fake=lambda fake: fake.set_param(name, value))
    assert result.exit_code == 2 and words in result.extra["detail"], result.extra["detail"]
    never_armed(result, probe)


# ---------------------------------------------------------------------------- fences, disarm

FENCES = [  # (case, [safety.geofence] table, words in the one-line error)
    ("a box that excludes home", {"kind": "box", "north_m": [3.0, 60.0], "east_m": [-30.0, 30.0]}, "take-off"),
    ("a ceiling below the course", {"kind": "box", "alt_max_m": 1.5}, "climb"),
    ("a 1 m cylinder", {"kind": "cylinder", "radius_m": 1.0}, "gate 1"),
]


@pytest.mark.parametrize(("case", "fence", "words"), FENCES, ids=[c[0] for c in FENCES])
def test_a_fence_that_cannot_hold_the_course_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        case: str, fence: dict[str, Any], words: str) -> None:
    import json

    from app.cli import main
    from sim_bridge.world.vehicle import SimVehicle

    track = tmp_path / "two.json"
    track.write_text(json.dumps({"name": "two", "start": {"position_ned_m": [0, 0, 0], "yaw_rad": 0},
                                 "gates": [{"position_ned_m": list(g.position_ned_m), "yaw_rad": g.yaw_rad}
                                           for g in TWO_GATES.gates]}))
    with FakePx4(SimVehicle(TWO_GATES), "udpin://127.0.0.1:0").start() as fake:
        table = "\n".join(f"{k} = {json.dumps(v)}" for k, v in fence.items())
        cfg = tmp_path / "fly.toml"
        cfg.write_text(f'[link]\nurl = "{fake.client_url}"\n[course]\ntrack = "two.json"\n'
                       f"[safety.geofence]\n{table}\n")
        assert main(["fly", "--config", str(cfg)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        time.sleep(0.2)
        snap = fake.snapshot()
    assert len(err) == 1 and "geofence" in err[0] and words in err[0], err
    assert not snap.armed and snap.mode.name != "OFFBOARD"


def test_a_vehicle_that_stays_armed_on_the_ground_is_disarmed(perception: Perception, tmp_path: Path) -> None:
    result, probe, records = fly(perception, tmp_path, FaultConfig(no_auto_disarm=True))
    ended_landed_and_safe(result, probe, records, "course_done", 0)
    assert any(r["kind"] == "command" and r["command"] == "disarm" and r["result"] == "ok" for r in records)


def test_unsafe_config_bounds_parse() -> None:
    # The freshness and failsafe bounds are ordinary config keys, checked like the rest.
    cfg = parse_config({"safety": {"telemetry_max_age_s": 0.1, "px4_offboard_loss_max_s": 2.0}})
    assert cfg.safety.telemetry_max_age_s == 0.1 and cfg.safety.px4_offboard_loss_max_s == 2.0
