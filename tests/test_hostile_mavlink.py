"""Hostile MAVLink at the fake PX4: NaN/inf/out-of-range fields and garbage datagrams never end its loop.

Each table is one class of input, sent by a pymavlink client over loopback UDP to a fake on an ephemeral
port. Commands are read as PX4 reads them (NaN = default where a parameter has one, DENIED where a
required value is not finite or out of range, UNSUPPORTED for unknown commands); invalid setpoints are
ignored; PARAM_SET with a bad value is refused and the old value echoed. After every case the loop must
still be alive and answering.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4 import codec as codec
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import UdpMavClient
from sim_bridge.world.tracks import paper_track
from sim_bridge.world.vehicle import FlightMode, SimVehicle

pytestmark = pytest.mark.e2e

NAN, INF = math.nan, math.inf
ACCEPTED, DENIED = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
ARM, SET_MODE = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_CMD_DO_SET_MODE
TAKEOFF, LAND, RTL = mavlink2.MAV_CMD_NAV_TAKEOFF, mavlink2.MAV_CMD_NAV_LAND, mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH
REQUEST, INTERVAL = mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
CUSTOM = float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


@pytest.fixture
def link() -> Iterator[tuple[FakePx4, UdpMavClient]]:
    fake = FakePx4(SimVehicle(paper_track(), seed=2), "udpin://127.0.0.1:0").start()
    client = UdpMavClient(("127.0.0.1", fake.bound_port))
    client.heartbeat()
    try:
        yield fake, client
    finally:
        client.close()
        fake.close()  # re-raises a loop failure


def assert_alive(fake: FakePx4, client: UdpMavClient) -> None:
    """The loop has not died: no stored error, and it still answers a command."""
    assert fake.error is None
    ack = client.command(REQUEST, float(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert ack is not None and ack.result == ACCEPTED, "fake PX4 loop stopped answering"


def p7(*params: float) -> list[float]:
    return list(params) + [NAN] * (7 - len(params))


# ---------------------------------------------------------------------------- COMMAND_LONG / COMMAND_INT params

COMMAND_CASES = [
    # arm/disarm: param1 must round to 0 or 1; param2 NaN is "not forced"
    ("arm NaN", ARM, p7(NAN), DENIED),
    ("arm inf", ARM, p7(INF), DENIED),
    ("arm -inf", ARM, p7(-INF), DENIED),
    ("arm 2", ARM, p7(2.0), DENIED),
    ("arm -1", ARM, p7(-1.0), DENIED),
    ("arm 1e30", ARM, p7(1e30), DENIED),
    ("arm 1, force NaN", ARM, p7(1.0, NAN), ACCEPTED),
    ("disarm 0, force inf", ARM, p7(0.0, INF), ACCEPTED),
    # set mode: base and main mode must be whole numbers 0..255 (sub mode NaN = none)
    ("mode base NaN", SET_MODE, p7(NAN, 4.0, 3.0), DENIED),
    ("mode main NaN", SET_MODE, p7(CUSTOM, NAN, 3.0), DENIED),
    ("mode all NaN", SET_MODE, p7(), DENIED),
    ("mode main inf", SET_MODE, p7(CUSTOM, INF, 3.0), DENIED),
    ("mode sub inf", SET_MODE, p7(CUSTOM, 4.0, INF), DENIED),
    ("mode main 300", SET_MODE, p7(CUSTOM, 300.0, 0.0), DENIED),
    ("mode main -4", SET_MODE, p7(CUSTOM, -4.0, 3.0), DENIED),
    ("mode main 4.5", SET_MODE, p7(CUSTOM, 4.5, 3.0), DENIED),
    ("mode base 1e30", SET_MODE, p7(1e30, 4.0, 3.0), DENIED),
    ("mode hold", SET_MODE, p7(CUSTOM, 4.0, 3.0), ACCEPTED),
    ("mode manual, sub NaN", SET_MODE, p7(CUSTOM, 1.0, NAN), ACCEPTED),
    # takeoff when disarmed: denied by the commander, whatever the altitude
    ("takeoff disarmed NaN", TAKEOFF, p7(), DENIED),
    # land / RTL take no required parameter: NaN everywhere is the default
    ("land NaN", LAND, p7(), ACCEPTED),
    ("rtl NaN", RTL, p7(), ACCEPTED),
    # request message: a whole message id 0..2^24-1
    ("request NaN", REQUEST, p7(NAN), DENIED),
    ("request inf", REQUEST, p7(INF), DENIED),
    ("request -1", REQUEST, p7(-1.0), DENIED),
    ("request 1e30", REQUEST, p7(1e30), DENIED),
    ("request 33.5", REQUEST, p7(33.5), DENIED),
    ("request unknown id", REQUEST, p7(16_000_000.0), UNSUPPORTED),
    ("request global position", REQUEST, p7(33.0), ACCEPTED),
    # message interval: a message id and a finite interval
    ("interval id NaN", INTERVAL, p7(NAN, 1e5), DENIED),
    ("interval NaN", INTERVAL, p7(32.0, NAN), DENIED),
    ("interval inf", INTERVAL, p7(32.0, INF), DENIED),
    ("interval -inf", INTERVAL, p7(32.0, -INF), DENIED),
    ("interval 10 Hz", INTERVAL, p7(32.0, 1e5), ACCEPTED),
    # unknown commands
    ("unknown 0", 0, p7(NAN), UNSUPPORTED),
    ("unknown 65535", 65535, p7(INF, NAN, -INF), UNSUPPORTED),
]


@pytest.mark.parametrize("use_int", [False, True], ids=["long", "int"])
@pytest.mark.parametrize("name, command, params, expected", COMMAND_CASES, ids=[c[0] for c in COMMAND_CASES])
def test_command_params(link: tuple[FakePx4, UdpMavClient], name: str, command: int, params: list[float],
                        expected: int, use_int: bool) -> None:
    fake, client = link
    if use_int:  # COMMAND_INT carries params 5 and 6 as integers (x, y); the fake reads none of them
        params = params[:4] + [0.0, 0.0] + params[6:]
    ack = client.command(command, *params, use_int=use_int)
    assert ack is not None, f"{name}: no COMMAND_ACK"
    assert ack.result == expected, f"{name}: result {ack.result}, expected {expected}"
    assert_alive(fake, client)


TAKEOFF_ALTITUDES = [
    # (param7 relative to home, accepted, MIS_TAKEOFF_ALT after)
    ("NaN: MIS_TAKEOFF_ALT", NAN, ACCEPTED, 2.5),
    ("3 m above home", 3.0, ACCEPTED, 3.0),
    ("below home: MIS_TAKEOFF_ALT", -5.0, ACCEPTED, 2.5),
    ("inf", INF, DENIED, 2.5),
    ("-inf", -INF, DENIED, 2.5),
    ("1000 km", 1e6, DENIED, 2.5),
    ("1e38", 3e38, DENIED, 2.5),
]


@pytest.mark.parametrize("name, rel_m, expected, alt_after", TAKEOFF_ALTITUDES, ids=[c[0] for c in TAKEOFF_ALTITUDES])
def test_takeoff_altitude(link: tuple[FakePx4, UdpMavClient], name: str, rel_m: float, expected: int,
                          alt_after: float) -> None:
    fake, client = link
    assert client.command(ARM, 1.0).result == ACCEPTED
    amsl = fake.vehicle.home_alt_m + rel_m if math.isfinite(rel_m) and abs(rel_m) < 1e30 else rel_m
    ack = client.command(TAKEOFF, *p7(NAN, NAN, NAN, NAN, NAN, NAN, amsl))
    assert ack is not None and ack.result == expected
    assert fake.vehicle.get_param("MIS_TAKEOFF_ALT") == pytest.approx(alt_after)
    assert_alive(fake, client)
    assert (fake.snapshot().mode is FlightMode.TAKEOFF) == (expected == ACCEPTED)


# ---------------------------------------------------------------------------- SET_POSITION_TARGET_LOCAL_NED

POS_ONLY = 0x9F8  # velocity, acceleration and yaw rate ignored
POS_VEL = 0x9C0
VEL_ONLY = 0x9C7
SETPOINT_CASES = [
    # (mask, pos, vel, acc, yaw, yaw_rate, flown)
    ("position", POS_ONLY, (1.0, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, True),
    ("NaN position component: uncontrolled", POS_ONLY, (NAN, NAN, -3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, True),
    ("inf in a masked field", POS_ONLY, (1.0, 2.0, -3.0), (INF, NAN, -INF), (INF,) * 3, 0.0, INF, True),
    ("inf position", POS_ONLY, (INF, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, False),
    ("-inf position", POS_ONLY, (1.0, 2.0, -INF), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, False),
    ("position 1e30", POS_ONLY, (1e30, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, False),
    ("position 20 km", POS_ONLY, (0.0, 20_000.0, -3.0), (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, False),
    ("inf velocity", POS_VEL, (1.0, 2.0, -3.0), (INF, 0.0, 0.0), (0.0,) * 3, 0.0, 0.0, False),
    ("velocity 1e4 m/s", VEL_ONLY, (0.0,) * 3, (1e4, 0.0, 0.0), (0.0,) * 3, 0.0, 0.0, False),
    ("inf acceleration", 0x9C0 & ~0x1C0, (1.0, 2.0, -3.0), (0.0,) * 3, (0.0, -INF, 0.0), 0.0, 0.0, False),
    ("inf yaw", POS_ONLY, (1.0, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, INF, 0.0, False),
    ("NaN yaw: uncontrolled", POS_ONLY, (1.0, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, NAN, 0.0, True),
    ("inf yaw rate", VEL_ONLY & ~0x800, (0.0,) * 3, (1.0, 0.0, 0.0), (0.0,) * 3, NAN, INF, False),
    ("all NaN", 0, (NAN,) * 3, (NAN,) * 3, (NAN,) * 3, NAN, NAN, False),
]


@pytest.mark.parametrize("name, mask, pos, vel, acc, yaw, rate, flown", SETPOINT_CASES,
                         ids=[c[0] for c in SETPOINT_CASES])
def test_setpoint_validity(name: str, mask: int, pos: tuple[float, float, float], vel: tuple[float, float, float],
                           acc: tuple[float, float, float], yaw: float, rate: float, flown: bool) -> None:
    sp = codec.setpoint_from_target(mask, mavlink2.MAV_FRAME_LOCAL_NED, pos, vel, acc, yaw, rate)
    assert (sp is not None) == flown, name
    if sp is not None:
        for vec in (sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2):
            assert vec is None or not any(math.isinf(c) for c in vec)


@pytest.mark.parametrize("name, mask, pos, vel, acc, yaw, rate, flown", SETPOINT_CASES,
                         ids=[c[0] for c in SETPOINT_CASES])
def test_setpoint_over_udp(link: tuple[FakePx4, UdpMavClient], name: str, mask: int, pos: tuple[float, ...],
                           vel: tuple[float, ...], acc: tuple[float, ...], yaw: float, rate: float,
                           flown: bool) -> None:
    fake, client = link
    for _ in range(3):
        client.send(client.mav.set_position_target_local_ned_encode(0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, mask,
                                                                    *pos, *vel, *acc, yaw, rate))
    assert_alive(fake, client)  # the command round trip also orders: the setpoints were handled before it
    assert fake.counters["setpoints"] == (3 if flown else 0), name
    if not flown:
        assert fake.counters["setpoints_invalid"] + fake.counters["setpoints_ignored"] == 3


def test_invalid_setpoint_stream_does_not_enable_offboard(link: tuple[FakePx4, UdpMavClient]) -> None:
    """A stream of invalid setpoints is no offboard signal: OFFBOARD stays refused after 1.2 s of it."""
    fake, client = link
    for _ in range(30):
        client.send(client.mav.set_position_target_local_ned_encode(0, 1, 1, mavlink2.MAV_FRAME_LOCAL_NED,
                                                                    POS_ONLY, INF, 0.0, -2.0, *(0.0,) * 6, 0.0,
                                                                    0.0))
        client.receive(0.04)
    assert client.command(SET_MODE, CUSTOM, 6.0, 0.0).result == DENIED
    text = client.wait_for("STATUSTEXT", 1.0, lambda m: "setpoint ignored" in m.text)
    assert text is not None or fake.counters["setpoints_invalid"] == 30
    assert fake.counters["setpoints_invalid"] == 30


# ---------------------------------------------------------------------------- PARAM_SET

PARAM_CASES = [
    # (name, value sent, value echoed)
    ("COM_OF_LOSS_T", 0.5, 0.5),
    ("COM_OF_LOSS_T", NAN, 1.0),
    ("COM_OF_LOSS_T", INF, 1.0),
    ("COM_OF_LOSS_T", -INF, 1.0),
    ("COM_OF_LOSS_T", -1.0, 1.0),
    ("COM_OF_LOSS_T", 3e38, 1.0),
    ("MIS_TAKEOFF_ALT", 1e6, 2.5),
    ("MIS_TAKEOFF_ALT", 10.0, 10.0),
    ("MPC_XY_CRUISE", 0.0, 5.0),
]


@pytest.mark.parametrize("name, value, echoed", PARAM_CASES, ids=[f"{c[0]}={c[1]}" for c in PARAM_CASES])
def test_param_set_values(link: tuple[FakePx4, UdpMavClient], name: str, value: float, echoed: float) -> None:
    fake, client = link
    client.send(client.mav.param_set_encode(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))
    reply = client.wait_for("PARAM_VALUE", 2.0, lambda m: codec.param_id_text(m.param_id) == name)
    assert reply is not None and reply.param_value == pytest.approx(echoed)
    assert fake.vehicle.get_param(name) == pytest.approx(echoed)
    assert_alive(fake, client)


PARAM_ODDITIES = [
    ("unknown name", b"NO_SUCH_PARAM", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32),
    ("non-ascii name", b"\xff\xfe\x00COM", 1.0, mavlink2.MAV_PARAM_TYPE_REAL32),
    ("empty name", b"", NAN, mavlink2.MAV_PARAM_TYPE_REAL32),
    ("int param sent NaN bits", b"SYS_HITL", NAN, mavlink2.MAV_PARAM_TYPE_INT32),
    ("real param sent as INT32", b"COM_OF_LOSS_T", struct.unpack("<f", struct.pack("<i", 7))[0],
     mavlink2.MAV_PARAM_TYPE_INT32),
    ("type 255", b"COM_OF_LOSS_T", 0.7, 255),
]


@pytest.mark.parametrize("name, param_id, value, ptype", PARAM_ODDITIES, ids=[c[0] for c in PARAM_ODDITIES])
def test_param_oddities_keep_the_loop(link: tuple[FakePx4, UdpMavClient], name: str, param_id: bytes,
                                      value: float, ptype: int) -> None:
    fake, client = link
    client.send(client.mav.param_set_encode(1, 1, param_id, value, ptype))
    client.send(client.mav.param_request_read_encode(1, 1, param_id, -1))
    client.send(client.mav.param_request_read_encode(1, 1, b"", 32767))
    assert_alive(fake, client)
    assert math.isfinite(fake.vehicle.get_param("COM_OF_LOSS_T"))


# ---------------------------------------------------------------------------- garbage on the wire


def _frame(msg: object, client: UdpMavClient) -> bytes:
    return msg.pack(client.mav)  # type: ignore[attr-defined]


GARBAGE = [
    ("empty datagram", lambda c: b""),
    ("one byte", lambda c: b"\xfd"),
    ("random bytes", lambda c: bytes((i * 73 + 41) % 256 for i in range(512))),
    ("64 KiB of 0xfd", lambda c: b"\xfd" * 65000),
    ("truncated COMMAND_LONG", lambda c: _frame(c.mav.command_long_encode(1, 1, SET_MODE, 0, NAN, 1, 2, 3, 4, 5, 6),
                                                c)[:20]),
    ("bad CRC", lambda c: (lambda b: b[:-2] + bytes([b[-2] ^ 0xFF, b[-1]]))(
        _frame(c.mav.command_long_encode(1, 1, SET_MODE, 0, NAN, NAN, NAN, 0, 0, 0, 0), c))),
    ("unknown message id", lambda c: bytes([0xFD, 4, 0, 0, 0, 255, 190, 0xFF, 0xFF, 0xFF, 1, 2, 3, 4, 0, 0])),
    ("MAVLink 1 frame", lambda c: bytes([0xFE, 9, 0, 255, 190, 0]) + bytes(9) + b"\x00\x00"),
]


@pytest.mark.parametrize("name, make", GARBAGE, ids=[g[0] for g in GARBAGE])
def test_garbage_datagrams(link: tuple[FakePx4, UdpMavClient], name: str, make: object) -> None:
    fake, client = link
    data = make(client)  # type: ignore[operator]
    for _ in range(3):
        client.sock.sendto(data, client.addr)
    assert_alive(fake, client)
    assert fake.snapshot().mode is not None


# ---------------------------------------------------------------------------- the last line of defence

HANDLERS = [
    ("PARAM_SET", "_on_param_set", lambda c: c.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5,
                                                                     mavlink2.MAV_PARAM_TYPE_REAL32)),
    ("PARAM_REQUEST_READ", "_on_param_read", lambda c: c.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1)),
    ("SET_POSITION_TARGET_LOCAL_NED", "_on_position_target",
     lambda c: c.mav.set_position_target_local_ned_encode(0, 1, 1, 1, POS_ONLY, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)),
]


@pytest.mark.parametrize("kind, handler, make", HANDLERS, ids=[h[0] for h in HANDLERS])
def test_a_message_that_raises_is_dropped_and_warned_once(link: tuple[FakePx4, UdpMavClient],
                                                          capsys: pytest.CaptureFixture[str], kind: str,
                                                          handler: str, make: object) -> None:
    """Whatever raises inside a handler (here: a handler made to raise) costs that message only."""
    fake, client = link

    def boom(*_args: object) -> None:
        raise ValueError("cannot convert float NaN to integer")

    with fake.lock:
        setattr(fake, handler, boom)
    for _ in range(3):
        client.send(make(client))  # type: ignore[operator]
    warning = client.wait_for("STATUSTEXT", 2.0, lambda m: "malformed" in m.text)
    assert warning is not None and kind[:20] in warning.text
    assert_alive(fake, client)
    assert fake.counters["malformed"] == 3
    err = [line for line in capsys.readouterr().err.splitlines() if "malformed" in line]
    assert len(err) == 1 and kind in err[0] and "ValueError" in err[0]
