"""Offboard-loss failsafe and PX4 identity, seen by an independent raw pymavlink client.

The client streams setpoints, gets OFFBOARD, then goes silent: after
COM_OF_LOSS_T the fake must switch to HOLD (AUTO.LOITER), and after
COM_FAIL_ACT_T of hold to LAND, with the heartbeat's mode string following.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import UdpMavClient
from sim_bridge.world.tracks import paper_track
from sim_bridge.world.vehicle import SimVehicle

pytestmark = pytest.mark.e2e

HOVER_NED_M = (0.0, 0.0, -2.0)


@pytest.fixture
def fake() -> Iterator[FakePx4]:
    with FakePx4(SimVehicle(paper_track(), seed=3), "udpin://127.0.0.1:0") as f:
        yield f


@pytest.fixture
def client(fake: FakePx4) -> Iterator[UdpMavClient]:
    c = UdpMavClient(("127.0.0.1", fake.bound_port))
    c.heartbeat()
    yield c
    c.close()


def _read_param(client: UdpMavClient, name: str) -> float:
    client.send(client.mav.param_request_read_encode(1, 1, name.encode(), -1))
    msg = client.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert msg is not None, f"no PARAM_VALUE for {name}"
    assert msg.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
    return float(msg.param_value)


def _set_param(client: UdpMavClient, name: str, value: float) -> float:
    client.send(client.mav.param_set_encode(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))
    msg = client.wait_for("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert msg is not None, f"no PARAM_VALUE echo for {name}"
    return float(msg.param_value)


def _stream(client: UdpMavClient, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.send_position_target(HOVER_NED_M)
        client.receive(0.05)


def test_heartbeat_identifies_a_px4_quadrotor(client: UdpMavClient) -> None:
    hb = client.wait_for("HEARTBEAT", 2.0)
    assert hb is not None
    assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert mavutil.mode_string_v10(hb) == "LOITER"  # PX4 boots in AUTO.LOITER (Hold)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


def test_param_protocol_reads_lists_and_sets(client: UdpMavClient) -> None:
    assert _read_param(client, "COM_OF_LOSS_T") == pytest.approx(1.0)
    assert _set_param(client, "COM_OF_LOSS_T", 0.5) == pytest.approx(0.5)
    assert _read_param(client, "COM_OF_LOSS_T") == pytest.approx(0.5)
    # A refused value is answered with the value kept (PX4 semantics).
    assert _set_param(client, "COM_OF_LOSS_T", float("nan")) == pytest.approx(0.5)

    client.send(client.mav.param_request_list_encode(1, 1))
    seen: dict[str, float] = {}
    count = [0]

    def collect(m: object) -> None:
        if m.get_type() == "PARAM_VALUE":  # type: ignore[attr-defined]
            seen[m.param_id] = m.param_value  # type: ignore[attr-defined]
            count[0] = m.param_count  # type: ignore[attr-defined]

    client.wait_for("NEVER", 1.0, on_message=collect)
    assert count[0] == len(seen) and {"COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "MPC_LAND_SPEED"} <= set(seen)


def test_offboard_loss_holds_then_lands(fake: FakePx4, client: UdpMavClient) -> None:
    assert _set_param(client, "COM_OF_LOSS_T", 0.5) == pytest.approx(0.5)
    assert _set_param(client, "COM_FAIL_ACT_T", 1.5) == pytest.approx(1.5)
    _stream(client, 1.3)
    for cmd, params in ((mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
                        (mavlink2.MAV_CMD_DO_SET_MODE, (1.0, 6.0, 0.0))):
        ack = client.command(cmd, *params)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED, ack
    _stream(client, 3.0)
    hb = client.wait_for("HEARTBEAT", 1.0)
    assert hb is not None and mavutil.mode_string_v10(hb) == "OFFBOARD"
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    assert fake.snapshot().pos_ned_m[2] < -1.0

    last_setpoint_s = client.last_send_mono_s  # the client goes silent now
    changes: list[tuple[float, str]] = []

    def track(m: object) -> None:
        if m.get_type() == "HEARTBEAT":  # type: ignore[attr-defined]
            mode = mavutil.mode_string_v10(m)
            if not changes or changes[-1][1] != mode:
                changes.append((m.recv_mono_s - last_setpoint_s, mode))  # type: ignore[attr-defined]

    client.wait_for("NEVER", 3.5, on_message=track)
    modes = [m for _, m in changes]
    assert modes[:3] == ["OFFBOARD", "LOITER", "LAND"], changes
    t_hold, t_land = changes[1][0], changes[2][0]
    # HOLD after COM_OF_LOSS_T (0.5 s), LAND COM_FAIL_ACT_T (1.5 s) later; heartbeats are 10 Hz,
    # the vehicle stamps a setpoint at its last physics step (≤ 2.5 ms early).
    assert 0.5 - 0.01 <= t_hold < 0.5 + 0.3, changes
    assert 1.5 - 0.01 <= t_land - t_hold < 1.5 + 0.3, changes
    kinds = [e.kind for e in fake.vehicle.events]
    assert "failsafe" in kinds


def test_statustext_reports_failsafe(fake: FakePx4, client: UdpMavClient) -> None:
    assert _set_param(client, "COM_OF_LOSS_T", 0.3) == pytest.approx(0.3)
    _stream(client, 1.3)
    assert client.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 6.0, 0.0).result == mavlink2.MAV_RESULT_ACCEPTED
    _stream(client, 1.0)
    text = client.wait_for("STATUSTEXT", 2.0, lambda m: m.text.startswith("failsafe"))
    assert text is not None and text.severity == mavlink2.MAV_SEVERITY_WARNING
