"""The flight program over real MAVSDK against the fake PX4, one fault per flight, on a two-gate course.

Each flight is the whole stack in real time (asyncio shell, MAVSDK over loopback UDP, the camera as
MJPEG over HTTP read by OpenCV, the shipped networks). Each test checks the vehicle's resulting mode and
that no stale setpoint was flown: whenever the vehicle was in OFFBOARD, the program had sent a setpoint
within the last 0.35 s (MAVSDK's own 20 Hz re-send of an old setpoint does not count). Timing bounds are
generous; they only catch hangs or a safety rule that did not act.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.flight.assemble import make_selector
from app.flight.flight_log import read_log
from models.runtime.perception import Perception, load_perception
from sim_bridge.bench.link_audit import (
    SEED,
    STALE_S,
    TWO_GATES,
    ModeProbe,
    audit_config,
    offboard_problems,
    safety_problems,
)
from sim_bridge.flights.mavlink_race import fly_mavlink
from sim_bridge.flights.race import SimResult
from sim_bridge.px4.mavlink_io import NO_FAULTS, FaultConfig

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def perception() -> Perception:
    return load_perception("onnx")


def fly(perception: Any, tmp_path: Path, probe: ModeProbe, faults: FaultConfig = NO_FAULTS,
        **kw: Any) -> SimResult:
    cfg = kw.pop("cfg", audit_config())
    return fly_mavlink(TWO_GATES, cfg, perception, make_selector(cfg.planner.name), SEED, "none", faults,
                       log_path=tmp_path / "flight.jsonl", on_fake=probe.attach, on_setpoint=probe.on_setpoint,
                       **kw)


def assert_ended_safe(result: SimResult, probe: ModeProbe) -> None:
    assert offboard_problems(result, probe) == ()


class StallOnce:
    """Real perception that blocks once for `stall_s` at its `at`-th call (a hung inference)."""

    def __init__(self, inner: Perception, at: int, stall_s: float) -> None:
        self.inner, self.at, self.stall_s = inner, at, stall_s
        self.calls = 0
        self.onset: float | None = None

    def step(self, image: Any) -> Any:
        self.calls += 1
        if self.calls == self.at:
            self.onset = time.monotonic()
            time.sleep(self.stall_s)
        return self.inner.step(image)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class NaNAfter:
    """The real backend, whose DroNet output turns to NaN from its `at`-th call."""

    def __init__(self, inner: Any, at: int) -> None:
        self.inner, self.at, self.calls = inner, at, 0
        self.meta = inner.meta

    def dronet(self, image: Any) -> Any:
        self.calls += 1
        out = self.inner.dronet(image)
        return out * np.nan if self.calls >= self.at else out

    def covnet(self, seq: Any) -> Any:
        return self.inner.covnet(seq)


def test_perception_stall_holds_within_half_a_second(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    stalling = StallOnce(perception, at=20, stall_s=1.0)
    result = fly(stalling, tmp_path, probe)
    assert stalling.onset is not None
    hold_t = probe.first("HOLD", after_s=stalling.onset)
    assert hold_t is not None and hold_t - stalling.onset <= 0.5
    assert result.ended == "watchdog" and result.exit_code == 3
    assert not result.extra["armed_at_end"]
    assert_ended_safe(result, probe)
    safety = [r for r in read_log(tmp_path / "flight.jsonl") if r["kind"] == "safety" and r["event"] == "watchdog"]
    assert safety and safety[0]["channel"] == "perception"


def test_camera_disappears_in_flight(perception: Perception, tmp_path: Path) -> None:
    # Gone during the climb: the race starts blind, brakes and hovers (`safe`), then holds and lands.
    # (Gone at 3.5 m/s two metres before a gate, the `safe` brake at 2.5 m/s² cannot stop short of it.)
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, camera_drop_at_s=3.0)
    assert result.ended == "camera_lost" and result.exit_code == 3
    assert not result.extra["armed_at_end"]
    assert_ended_safe(result, probe)


def test_model_returning_nan(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    nan_perception = Perception(NaNAfter(perception.backend, at=15))
    result = fly(nan_perception, tmp_path, probe)
    assert result.ended == "perception_lost" and result.exit_code == 3
    ticks = [r for r in read_log(tmp_path / "flight.jsonl") if r["kind"] == "tick"]
    assert any(r["reason"] == "fault" and r["strategy"] == "safe" for r in ticks)
    assert not result.extra["armed_at_end"]
    assert_ended_safe(result, probe)


def test_link_drop_stops_commanding_and_exits_3(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(link_drop_at_s=5.0, link_drop_s=60.0))
    assert result.ended == "link_lost" and result.exit_code == 3
    drop_t = probe.modes[0][0] + 5.0
    assert probe.first("HOLD", after_s=drop_t) is not None  # PX4's own offboard-loss failsafe took over
    assert_ended_safe(result, probe)


def test_sigterm_mid_race_holds_lands_and_disarms(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    timer = threading.Timer(6.0, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        result = fly(perception, tmp_path, probe)
    finally:
        timer.cancel()
    assert result.ended == "shutdown" and result.exit_code == 0
    assert not result.extra["armed_at_end"]
    records = read_log(tmp_path / "flight.jsonl")
    phases = [r["to"] for r in records if r["kind"] == "mission"]
    assert phases[-3:] == ["hold", "landing", "landed"]
    assert records[-1]["kind"] == "end" and records[-1]["exit_code"] == 0
    assert_ended_safe(result, probe)


@pytest.mark.parametrize(("faults", "says"), [
    (FaultConfig(reject_commands=True), "arming refused"),
    (FaultConfig(reject_command_ids=(176,)), "offboard refused"),
], ids=["every-command", "offboard-only"])
def test_refused_start_is_a_clear_error_and_a_disarmed_vehicle(perception: Perception, tmp_path: Path,
                                                               faults: FaultConfig, says: str) -> None:
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, faults)
    assert result.exit_code == 3 and result.extra["phase"] == "preflight"
    assert says in result.extra["detail"]
    assert not result.extra["armed_at_end"]
    assert probe.first("OFFBOARD") is None


def test_arm_whose_ack_is_lost_ends_disarmed(perception: Perception, tmp_path: Path) -> None:
    # On a lossy link the arm can take effect while every acknowledgement is lost: the program reads a
    # refused arm, and it must not walk away from an armed vehicle.
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(lose_ack_command_ids=(400,)))
    assert result.exit_code == 3 and result.extra["phase"] == "preflight"
    assert "arming refused" in result.extra["detail"]
    assert any(armed for _, _, armed in probe.modes)  # the arm did take effect
    assert not result.extra["armed_at_end"]
    commands = [r["command"] for r in read_log(tmp_path / "flight.jsonl") if r["kind"] == "command"]
    assert "disarm" in commands
    assert probe.first("OFFBOARD") is None


def test_offboard_switch_whose_ack_is_lost_ends_disarmed_and_out_of_offboard(perception: Perception,
                                                                               tmp_path: Path) -> None:
    # The mode switch takes effect and its acknowledgement is lost: the program reads a refused offboard
    # start, and must leave neither an armed vehicle nor one in OFFBOARD waiting for the next stream.
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(lose_ack_command_ids=(176,)))
    assert result.exit_code == 3 and result.extra["phase"] == "preflight"
    assert "offboard refused" in result.extra["detail"]
    assert probe.first("OFFBOARD") is not None  # the switch did take effect
    assert not result.extra["armed_at_end"]
    commands = [r["command"] for r in read_log(tmp_path / "flight.jsonl") if r["kind"] == "command"]
    assert "disarm" in commands and "stop_offboard" in commands
    assert_ended_safe(result, probe)


def test_land_whose_first_send_is_lost_keeps_streaming_until_land_shows(perception: Perception,
                                                                         tmp_path: Path) -> None:
    # The vehicle stays in OFFBOARD until MAVSDK's retry of LAND gets through (about half a second): the
    # program must keep sending a fresh hover target until then, not leave PX4 with its last race setpoint.
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(lose_first_command_ids=(21,)))
    assert result.exit_code == 0 and result.success
    landing = next(r["t_s"] for r in read_log(tmp_path / "flight.jsonl")
                   if r["kind"] == "mission" and r["to"] == "landing")
    shown = probe.first("LAND", after_s=landing)
    assert shown is not None and shown - landing > STALE_S  # the lost send did delay the mode change
    assert_ended_safe(result, probe)


def test_packet_loss_completes_or_ends_safe(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(packet_loss_pct=20.0, seed=3))
    assert safety_problems(result, probe) == (), (result.ended, result.extra)  # offboard_problems among them


def test_pilot_takeover_stops_commanding_and_the_app_stays_out(perception: Perception, tmp_path: Path) -> None:
    probe = ModeProbe()
    result = fly(perception, tmp_path, probe, FaultConfig(takeover_at_s=5.5))
    assert result.ended == "takeover" and result.exit_code == 3
    took = probe.first("POSCTL")
    assert took is not None
    # After the takeover the program never asks for anything again: the pilot's mode stays, no OFFBOARD.
    assert all(m == "POSCTL" for t, m, _ in probe.modes if t >= took)
    assert not [r for r in read_log(tmp_path / "flight.jsonl")
                if r["kind"] == "command" and r["t_s"] >= took and r["command"] in ("hold", "land")]
    assert_ended_safe(result, probe)
