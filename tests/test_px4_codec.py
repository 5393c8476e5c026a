"""Unit tests of the fake PX4's pure parts: URLs, setpoints, param encoding, mode words, link faults."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from app.core.modes import FlightMode, LandedState
from sim_bridge.px4 import codec as codec
from sim_bridge.px4.mavlink_io import FaultConfig, FaultyUdpLink, MavlinkUrl, parse_mavlink_url
from sim_bridge.world.vehicle import mode_from_px4

NAN3 = (math.nan, math.nan, math.nan)


# ---------------------------------------------------------------------------- URLs


@pytest.mark.parametrize("url, expected", [
    ("udpin://127.0.0.1:14540", MavlinkUrl("udpin", "127.0.0.1", 14540)),
    ("udpin://0.0.0.0:0", MavlinkUrl("udpin", "0.0.0.0", 0)),
    ("udpout://localhost:14550", MavlinkUrl("udpout", "localhost", 14550)),
    ("udpout://[::1]:14550", MavlinkUrl("udpout", "::1", 14550)),
])
def test_parse_good_urls(url: str, expected: MavlinkUrl) -> None:
    assert parse_mavlink_url(url) == expected


@pytest.mark.parametrize("url, words", [
    ("udpin://:14540", "IP required"),
    ("udp://:14540", "deprecated"),
    ("tcp://127.0.0.1:5760", "expected udpin"),
    ("udpin://127.0.0.1", "expected udpin"),
    ("udpin://127.0.0.1:99999", "out of range"),
    ("udpout://127.0.0.1:0", "destination port"),
    ("serial:///dev/ttyTHS1:921600", "expected udpin"),
])
def test_parse_bad_urls_name_the_problem(url: str, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        parse_mavlink_url(url)


# ---------------------------------------------------------------------------- setpoints


def test_mavsdk_position_velocity_mask() -> None:
    sp = codec.setpoint_from_target(0x09C0, 1, (1.0, 2.0, -3.0), (0.5, 0.0, -0.1), NAN3, 0.3, math.nan)
    assert sp is not None
    np.testing.assert_allclose(sp.pos_ned_m, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(sp.vel_ned_m_s, [0.5, 0.0, -0.1])
    assert sp.acc_ned_m_s2 is None and sp.yaw_rad == pytest.approx(0.3) and sp.yaw_rate_rad_s is None


def test_position_only_mask_ignores_garbage_in_ignored_fields() -> None:
    sp = codec.setpoint_from_target(0x9F8, 1, (1.0, 2.0, -3.0), (9.0, 9.0, 9.0), (9.0, 9.0, 9.0), 0.0, 9.0)
    assert sp is not None and sp.vel_ned_m_s is None and sp.acc_ned_m_s2 is None and sp.yaw_rate_rad_s is None


def test_velocity_with_yaw_rate() -> None:
    mask = 1 | 2 | 4 | 64 | 128 | 256 | 1024
    sp = codec.setpoint_from_target(mask, 1, NAN3, (1.0, 0.0, 0.0), NAN3, math.nan, 0.2)
    assert sp is not None and sp.pos_ned_m is None and sp.yaw_rad is None
    assert sp.yaw_rate_rad_s == pytest.approx(0.2)


def test_partial_position_is_nan_and_partial_velocity_is_zero() -> None:
    # Altitude hold with horizontal velocity: z position, vx/vy velocity.
    sp = codec.setpoint_from_target(1 | 2 | 32 | 64 | 128 | 256, 1, (0.0, 0.0, -2.0), (1.0, 2.0, 5.0), NAN3,
                                    0.0, math.nan)
    assert sp is not None
    assert np.isnan(sp.pos_ned_m[:2]).all() and sp.pos_ned_m[2] == -2.0
    np.testing.assert_allclose(sp.vel_ned_m_s, [1.0, 2.0, 0.0])


def test_nan_values_count_as_ignored_and_empty_setpoints_are_none() -> None:
    assert codec.setpoint_from_target(0, 1, NAN3, NAN3, NAN3, math.nan, math.nan) is None
    assert codec.setpoint_from_target(0x0FFF, 1, (1.0, 1.0, 1.0), NAN3, NAN3, 0.0, 0.0) is None


def test_force_flag_and_other_frames_are_not_flown() -> None:
    acc_only = 1 | 2 | 4 | 8 | 16 | 32
    assert codec.setpoint_from_target(acc_only | 512, 1, NAN3, NAN3, (1.0, 0.0, 0.0), 0.0, math.nan) is None
    assert codec.setpoint_from_target(0x09C0, mavlink2.MAV_FRAME_BODY_NED, (1.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                      NAN3, 0.0, math.nan) is None


# ---------------------------------------------------------------------------- params and modes


@pytest.mark.parametrize("value", [0, 1, 1310988, -7, 2**31 - 1])
def test_int32_params_travel_bytewise(value: int) -> None:
    raw = codec.encode_param(value, mavlink2.MAV_PARAM_TYPE_INT32)
    assert codec.decode_param(raw, mavlink2.MAV_PARAM_TYPE_INT32) == value


def test_real32_params_are_plain_floats() -> None:
    assert codec.encode_param(0.5, mavlink2.MAV_PARAM_TYPE_REAL32) == 0.5
    assert codec.param_id_text(b"COM_OF_LOSS_T\x00\x00\x00") == "COM_OF_LOSS_T"


@pytest.mark.parametrize("mode, name", [
    (FlightMode.HOLD, "LOITER"), (FlightMode.OFFBOARD, "OFFBOARD"), (FlightMode.LAND, "LAND"),
    (FlightMode.TAKEOFF, "TAKEOFF"), (FlightMode.RTL, "RTL"), (FlightMode.MANUAL, "MANUAL"),
])
def test_heartbeat_mode_words_read_back_with_pymavlink(mode: FlightMode, name: str) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                              codec.base_mode_of(mode, True), codec.custom_mode_of(mode), 4)
    assert mavutil.mode_string_v10(hb) == name
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert mode_from_px4((hb.custom_mode >> 16) & 0xFF, hb.custom_mode >> 24) is mode


def test_landed_state_mapping() -> None:
    assert codec.landed_state_to_mav(LandedState.ON_GROUND) == mavlink2.MAV_LANDED_STATE_ON_GROUND
    assert codec.landed_state_to_mav(LandedState.TAKING_OFF) == mavlink2.MAV_LANDED_STATE_TAKEOFF


def test_position_target_echo_round_trips() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sp = codec.setpoint_from_target(0x09C0, 1, (1.0, 2.0, -3.0), (0.5, 0.0, 0.0), NAN3, 0.3, math.nan)
    assert sp is not None
    msg = codec.position_target_local_ned(mav, sp, 1.0)
    back = codec.setpoint_from_target(msg.type_mask, msg.coordinate_frame, (msg.x, msg.y, msg.z),
                                      (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw,
                                      msg.yaw_rate)
    assert msg.type_mask == 0x09C0 and back is not None
    np.testing.assert_allclose(back.pos_ned_m, sp.pos_ned_m, atol=1e-6)


# ---------------------------------------------------------------------------- link faults, on a given clock


def _pair(faults: FaultConfig) -> tuple[FaultyUdpLink, socket.socket]:
    link = FaultyUdpLink("udpin://127.0.0.1:0", faults)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(1.0)
    return link, peer


def _drain(link: FaultyUdpLink, now_s: float, expect: int, timeout_s: float = 2.0) -> int:
    """Receive until `expect` datagrams reached the socket (or timeout); returns how many got through."""
    got = 0
    end = time.monotonic() + timeout_s
    while link.stats.received + link.stats.dropped_in < expect and time.monotonic() < end:
        link.wait(0.01, now_s)
        got += len(link.receive(now_s))
    return got + len(link.receive(now_s))


def test_loss_rate_is_as_configured_and_seeded() -> None:
    results = []
    for _ in range(2):
        link, peer = _pair(FaultConfig(packet_loss_pct=25.0, seed=7))
        n = 2000
        for i in range(n):
            peer.sendto(i.to_bytes(4, "little"), link.local_address)
            if i % 200 == 199:
                _drain(link, 0.0, i + 1)
        _drain(link, 0.0, n)
        results.append(link.stats.received)
        for _ in range(n):
            link.send(b"x", 0.0)
        assert 0.21 < link.stats.dropped_out / n < 0.29
        link.close()
        peer.close()
    assert 0.71 < results[0] / 2000 < 0.79
    assert results[0] == results[1]  # same seed, same drops


def test_latency_holds_datagrams_until_due_in_order() -> None:
    link, peer = _pair(FaultConfig(latency_ms=100.0))
    peer.sendto(b"a", link.local_address)
    peer.sendto(b"b", link.local_address)
    time.sleep(0.05)
    assert link.receive(0.0) == []
    assert link.next_due_s() == pytest.approx(0.1)
    assert [d for d, _ in link.receive(0.1)] == [b"a", b"b"]
    link.send(b"reply", 0.2)  # to the last sender
    peer.settimeout(0.05)
    with pytest.raises(socket.timeout):
        peer.recv(100)
    link.flush(0.31)
    peer.settimeout(1.0)
    assert peer.recv(100) == b"reply"
    link.close()
    peer.close()


def test_link_drop_window_blocks_both_directions() -> None:
    faults = FaultConfig(link_drop_at_s=1.0, link_drop_s=2.0)
    assert not faults.link_down(0.99) and faults.link_down(1.0) and faults.link_down(2.99)
    assert not faults.link_down(3.0)
    link, peer = _pair(faults)
    peer.sendto(b"early", link.local_address)
    assert _drain(link, 0.5, 1) == 1
    link.send(b"lost", 1.5)
    peer.sendto(b"lost", link.local_address)
    assert _drain(link, 1.5, 2) == 0
    link.send(b"back", 3.0)
    assert peer.recv(100) == b"back"
    assert link.stats.dropped_out == 1 and link.stats.dropped_in == 1
    link.close()
    peer.close()


def test_fault_config_validates() -> None:
    with pytest.raises(ValueError, match="packet_loss_pct"):
        FaultConfig(packet_loss_pct=120.0)
    with pytest.raises(ValueError, match="freeze_mode"):
        FaultConfig(freeze_mode="frozen")
    assert FaultConfig(reject_command_ids=(400,)).rejects(400)
    assert not FaultConfig(reject_command_ids=(400,)).rejects(176)
    assert FaultConfig(reject_commands=True).rejects(512)
