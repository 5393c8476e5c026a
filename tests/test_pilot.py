"""The pilot's side: start triggers (an RC switch, the ground station's MAV_CMD_USER_1), the RC switch as an
abort, and what the ground station hears (STATUSTEXT), all read on the fake PX4's side of the link."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import pytest

from app.core.modes import FlightMode, LandedState
from app.flight.announcer import STATUSTEXT_CHARS, Announcer, Severity, chunks
from app.flight.signals import StartKind, StartTrigger
from firmware_interface.mavsdk_link import MAV_CMD_USER_1, OWN_COMPONENT_ID
from firmware_interface.protocol import VehicleTelemetry

# ---------------------------------------------------------------------------- pure parts


def test_start_triggers_parse() -> None:
    rc = StartTrigger.parse("rc:7>1800")
    assert (rc.kind, rc.rc_channel, rc.rc_above_us) == (StartKind.RC, 7, 1800)
    assert StartTrigger.parse("gcs").kind is StartKind.GCS
    for bad in ("rc:0>1800", "rc:19>1800", "rc:7>3000", "rc:7", "rc:7<1800", "gcs:1"):
        with pytest.raises(ValueError, match="rc:CHANNEL>PWM"):
            StartTrigger.parse(bad)


def _tel(rc_us: tuple[int, ...], rc_t_s: float) -> VehicleTelemetry:
    return VehicleTelemetry(0.0, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), (0, 0, 0), False, FlightMode.HOLD,
                            LandedState.ON_GROUND, False, rc_us=rc_us, rc_t_s=rc_t_s)


def test_the_rc_switch_reads_on_off_or_unknown() -> None:
    sw = StartTrigger.parse("rc:3>1700")
    assert sw.rc_on(_tel((1500, 1500, 1900), 10.0), 10.2) is True
    assert sw.rc_on(_tel((1500, 1500, 1100), 10.0), 10.2) is False
    assert sw.rc_on(_tel((1500, 1500, 1900), 10.0), 12.0) is None  # RC_CHANNELS too old
    assert sw.rc_on(_tel((1500, 1500), 10.0), 10.1) is None  # no such channel
    assert sw.rc_on(_tel((1500, 1500, 0), 10.0), 10.1) is None  # channel without a value
    assert sw.rc_on(_tel((), math.nan), 10.1) is None


def test_chunks_are_fifty_characters_and_end_visibly() -> None:
    assert chunks("short") == ["short"]
    two = chunks("x" * 70)
    assert [len(c) for c in two] == [50, 20]
    exact = chunks("y" * 100)
    assert [len(c) for c in exact] == [50, 50, 0]  # an exact fill gets an empty last chunk
    assert all(len(c) <= STATUSTEXT_CHARS for c in chunks("z" * 1000)) and len(chunks("z" * 1000)) == 4
    assert chunks("σ² high") == ["?? high"]  # STATUSTEXT is ASCII on most ground stations


class Heard:
    def __init__(self) -> None:
        self.sent: list[tuple[int, str, int, int]] = []

    def user_commands(self) -> int:
        return 0

    def send_statustext(self, severity: int, text: str, chunk_id: int = 0, chunk_seq: int = 0) -> None:
        self.sent.append((severity, text, chunk_id, chunk_seq))


def test_the_announcer_tells_the_story_and_limits_a_flood() -> None:
    link, now = Heard(), [0.0]
    a = Announcer(link, gates_total=3, burst=4, per_s=1.0, clock=lambda: now[0])
    a({"kind": "mission", "to": "race", "reason": "climbed"})
    a({"kind": "tick", "phase": "race", "target_gate": 1})
    a({"kind": "tick", "phase": "race", "target_gate": 1})  # the same gate: said once
    a({"kind": "mission", "to": "hold", "reason": "camera_lost", "detail": "no camera frame for 3.0 s"})
    assert a.said == [
        (Severity.NOTICE, "racing, gate 1 of 3"), (Severity.INFO, "gate 2 of 3"),
        (Severity.ERROR, "safe hover: camera lost: no camera frame for 3.0 s")]
    assert [t for _s, t, *_ in link.sent[:2]] == ["UDS: racing, gate 1 of 3", "UDS: gate 2 of 3"]
    for _ in range(5):  # one token left, then a flood
        a({"kind": "safety", "event": "setpoint_limited", "limits": ["speed"]})
    assert len(a.said) == 4
    now[0] = 10.0
    a({"kind": "mission", "to": "landed", "reason": "disarmed_on_ground"})
    assert a.said[-1] == (Severity.NOTICE, "landed, disarmed (+4 not sent)")


def test_an_unfamiliar_scene_is_said_once_when_it_starts_and_once_when_it_ends() -> None:
    a = Announcer(Heard(), gates_total=3)
    a({"kind": "mission", "to": "race", "reason": "climbed"})
    for reason, nu in (("track", 0.4), ("unfamiliar", 6.25), ("unfamiliar", 7.0), ("track", 0.5)):
        a({"kind": "tick", "phase": "race", "target_gate": 0, "reason": reason, "unfamiliarity": nu})
    assert a.said[1:] == [(Severity.WARNING, "unfamiliar scene, holding (nu 6.2)"),
                          (Severity.NOTICE, "scene familiar again, flying on")]


def test_a_long_line_goes_in_chunks_with_one_id() -> None:
    link = Heard()
    Announcer(link, 2).say(Severity.WARNING, "w" * 80)
    assert [(s, cid > 0, seq) for s, _t, cid, seq in link.sent] == [(4, True, 0), (4, True, 1)]
    assert len({cid for *_x, cid, _seq in link.sent}) == 1 and "".join(t for _s, t, *_ in link.sent) == \
        "UDS: " + "w" * 80


# ---------------------------------------------------------------------------- against the fake PX4


def _fly(tmp_path: Path, start: str, script: Any) -> tuple[Any, list[dict[str, Any]], Any]:
    from dataclasses import replace

    from app.flight.assemble import make_selector
    from app.flight.flight_log import read_log
    from models.runtime.perception import load_perception
    from sim_bridge.bench.link_audit import SEED, TWO_GATES, audit_config
    from sim_bridge.flights.mavlink_race import fly_mavlink

    cfg = audit_config()
    cfg = replace(cfg, mission=replace(cfg.mission, start=start))
    fakes: list[Any] = []

    def attach(fake: Any) -> None:
        fakes.append(fake)
        fake.on_tick(lambda now, v: script(fake, now, v), 0.02)

    log = tmp_path / "flight.jsonl"
    result = fly_mavlink(TWO_GATES, cfg, load_perception("onnx"), make_selector(cfg.planner.name), SEED, "none",
                         log_path=log, on_fake=attach)
    return result, read_log(log), fakes[0]


class RcPilot:
    """A pilot on the transmitter: once the program says it waits, a short blip of the switch (too short to
    start), then the switch on; 4 s into OFFBOARD, the switch off again."""

    def __init__(self) -> None:
        self.t_ready = self.t_blip = self.t_on = self.t_off = self.t_offboard = self.t_armed = math.nan
        self.lock = threading.Lock()

    def __call__(self, fake: Any, now: float, v: Any) -> None:
        if math.isnan(self.t_ready) and any("waiting for the start" in t for t in fake.texts()):
            self.t_ready = now
        if v.armed and math.isnan(self.t_armed):
            self.t_armed = now
        if math.isnan(self.t_ready):
            return
        if math.isnan(self.t_blip) and now > self.t_ready + 0.5:
            self.t_blip = now
            fake.set_rc(7, 1900)
        elif not math.isnan(self.t_blip) and math.isnan(self.t_on) and now > self.t_blip + 0.25:
            fake.set_rc(7, 1000)
            if now > self.t_blip + 1.5:
                self.t_on = now
                fake.set_rc(7, 1900)
        if v.mode.name == "OFFBOARD" and math.isnan(self.t_offboard):
            self.t_offboard = now
        if not math.isnan(self.t_offboard) and math.isnan(self.t_off) and now > self.t_offboard + 4.0:
            self.t_off = now
            fake.set_rc(7, 1000)


@pytest.mark.e2e
def test_an_rc_switch_starts_the_flight_and_switched_off_lands_it(tmp_path: Path) -> None:
    pilot = RcPilot()
    result, records, fake = _fly(tmp_path, "rc:7>1800", pilot)
    assert not pilot.t_armed < pilot.t_on  # the blip (0.25 s, under the 0.5 s hold) did not start it
    assert pilot.t_on + 0.5 <= pilot.t_armed < pilot.t_on + 5.0
    assert (result.ended, result.exit_code) == ("pilot_abort", 0), result.extra
    assert not result.extra["armed_at_end"]
    phases = [(r["to"], r["reason"]) for r in records if r["kind"] == "mission"]
    assert ("hold", "pilot_abort") in phases and phases[-1][0] == "landed"
    hold_t = next(r["t_s"] for r in records if r["kind"] == "mission" and r["to"] == "hold")
    texts = fake.texts()
    for words in ("ready, waiting for the start: RC channel 7 above 1800 us", "armed, climbing",
                  "racing, gate 1 of 2", "safe hover: pilot abort: RC channel 7 switched off", "landing:",
                  "landed, disarmed", "done: landed, pilot_abort (exit 0)"):
        assert any(words in t for t in texts), (words, texts)
    assert all(t.startswith("UDS: ") for t in texts)
    assert {h.src_component for h in fake.heard_texts} == {OWN_COMPONENT_ID}
    severities = {h.text: h.severity for h in fake.heard_texts}
    assert severities["UDS: armed, climbing to the first gate"] == Severity.NOTICE
    assert hold_t > 0


class GcsPilot:
    """QGroundControl's custom action: MAV_CMD_USER_1 to the companion, 1 s after the program says it waits."""

    def __init__(self) -> None:
        self.t_ready = self.t_sent = math.nan

    def __call__(self, fake: Any, now: float, v: Any) -> None:
        if math.isnan(self.t_ready) and any("waiting for the start" in t for t in fake.texts()):
            self.t_ready = now
        if not math.isnan(self.t_ready) and math.isnan(self.t_sent) and now > self.t_ready + 1.0:
            self.t_sent = now
            fake.send_gcs_command(MAV_CMD_USER_1, OWN_COMPONENT_ID)


@pytest.mark.e2e
def test_the_ground_stations_command_starts_the_flight(tmp_path: Path) -> None:
    pilot = GcsPilot()
    result, records, fake = _fly(tmp_path, "gcs", pilot)
    assert (result.ended, result.exit_code) == ("course_done", 0), result.extra
    assert [(c, r) for _t, c, r in fake.gcs_acks] == [(MAV_CMD_USER_1, 0)]  # acknowledged, accepted
    arm = next(r["t_s"] for r in records if r["kind"] == "command" and r["command"] == "arm")
    ready = next(r["t_s"] for r in records if r["kind"] == "status" and "waiting for the start" in r["text"])
    assert arm - ready > 0.9  # it waited for the command
    assert any("ground station: MAV_CMD_USER_1" in t for t in fake.texts())


@pytest.mark.e2e
def test_a_file_starts_the_flight_once_it_appears(tmp_path: Path) -> None:
    go = tmp_path / "go"
    seen: dict[str, float] = {}

    def bench_hand(fake: Any, now: float, v: Any) -> None:
        if "ready" not in seen and any("waiting for the start: touch" in t for t in fake.texts()):
            seen["ready"] = now
        if "ready" in seen and "touched" not in seen and now > seen["ready"] + 1.0:
            go.touch()
            seen["touched"] = now
        if v.armed and "armed" not in seen:
            seen["armed"] = now

    result, _records, _fake = _fly(tmp_path, f"file:{go}", bench_hand)
    assert (result.ended, result.exit_code) == ("course_done", 0), result.extra
    assert seen["ready"] + 1.0 < seen["touched"] <= seen["armed"]  # it waited for the file, then flew
