"""End to end: the real MAVSDK 4.1 binding, through MavsdkAutopilot, flies the fake PX4 around `paper`.

The fake runs in a background thread on an ephemeral loopback port; a scripted
pilot that knows the true gate poses (sim_bridge.flights.scripted_pilot) streams
position + velocity setpoints at 20 Hz. Timeouts only catch hangs.
"""

from __future__ import annotations

import asyncio
import bisect
import socket
import time
from collections.abc import AsyncIterator, Iterator

import numpy as np
import pytest

from firmware_interface.mavsdk_link import MavsdkAutopilot
from firmware_interface.protocol import Autopilot, AutopilotError, NedSetpoint
from sim_bridge.flights.scripted_pilot import ScriptedPilot
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import FaultConfig
from sim_bridge.world.tracks import paper_track
from sim_bridge.world.vehicle import SimVehicle

pytestmark = pytest.mark.e2e

SETPOINT_PERIOD_S = 0.05  # 20 Hz


class TruthLog:
    """The vehicle's true position at every loop iteration, on the fake's clock (an on_tick hook)."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.pos_ned_m: list[np.ndarray] = []

    def __call__(self, now_s: float, vehicle: SimVehicle) -> None:
        self.t_s.append(vehicle.t_s)
        self.pos_ned_m.append(vehicle.state.pos_ned_m.copy())

    def nearest_error_m(self, pos_ned_m: np.ndarray, t_lo_s: float, t_hi_s: float) -> float:
        """Smallest distance from pos to any true position logged in [t_lo, t_hi]."""
        i, j = bisect.bisect_left(self.t_s, t_lo_s), bisect.bisect_right(self.t_s, t_hi_s)
        if i >= j:
            return float("inf")
        return float(np.min(np.linalg.norm(np.array(self.pos_ned_m[i:j]) - pos_ned_m, axis=1)))


@pytest.fixture
def fake() -> Iterator[FakePx4]:
    with FakePx4(SimVehicle(paper_track(), seed=0), "udpin://127.0.0.1:0") as f:
        yield f


@pytest.fixture
async def autopilot(fake: FakePx4) -> AsyncIterator[MavsdkAutopilot]:
    ap = MavsdkAutopilot()
    await asyncio.wait_for(ap.connect(fake.client_url, timeout_s=10.0), 20.0)
    try:
        yield ap
    finally:
        await asyncio.wait_for(ap.close(), 20.0)


async def _fly_course(ap: MavsdkAutopilot, fake: FakePx4, truth: TruthLog) -> list[tuple[float, np.ndarray]]:
    """Arm, offboard, fly the scripted pilot; returns MAVSDK position samples on the fake's clock."""
    pilot = ScriptedPilot(paper_track())
    samples: list[tuple[float, np.ndarray]] = []
    await ap.wait_healthy(timeout_s=10.0)
    await ap.arm()
    first = pilot.setpoint(0.0)
    await ap.start_offboard(NedSetpoint(first.pos_ned_m, first.yaw_rad, first.vel_ned_m_s))
    t_start = time.monotonic()
    last_sample_t = float("nan")
    while (t := time.monotonic() - t_start) < pilot.duration_s + 2.0:
        sp = pilot.setpoint(t)
        ap.set_position_velocity_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.yaw_rad)
        tel = ap.telemetry()
        if tel.t_s != last_sample_t:
            last_sample_t = tel.t_s
            samples.append((tel.t_s - fake.t0_mono_s, tel.pos_ned_m.copy()))
        if fake.snapshot().outcome not in (None, "success"):
            break
        await asyncio.sleep(SETPOINT_PERIOD_S)
    return samples


async def test_mavsdk_flies_paper_course_through_fake_px4(fake: FakePx4, autopilot: MavsdkAutopilot) -> None:
    ap: Autopilot = autopilot
    assert isinstance(ap, Autopilot)
    truth = TruthLog()
    fake.on_tick(truth)
    samples = await asyncio.wait_for(_fly_course(autopilot, fake, truth), 120.0)

    snap = fake.snapshot()
    crash_kinds = ("gate_collision", "missed_gate", "ground", "geofence")
    crashes = [e for e in fake.vehicle.events if e.kind in crash_kinds]
    assert crashes == [], crashes
    assert snap.gates_passed == snap.gates_total == 7
    assert snap.outcome == "success"

    # Every MAVSDK sample equals the truth at some instant of the 150 ms before it arrived (link + loop lag).
    errors = [truth.nearest_error_m(p, t - 0.15, t) for t, p in samples]
    assert len(samples) > 200
    assert max(errors) < 0.05, f"worst telemetry error {max(errors):.3f} m"

    # Hovering at the end: MAVSDK's newest sample is still the truth of the moment it was sent. Compared with
    # the truth of the same 150 ms window as above, not with the simulator "now": under load the newest sample
    # can be a few tens of milliseconds old while the drone still drifts a few cm/s.
    tel, snap = autopilot.telemetry(), fake.snapshot()
    t_tel = tel.t_s - fake.t0_mono_s
    assert truth.nearest_error_m(tel.pos_ned_m, t_tel - 0.15, t_tel) < 0.05
    assert np.allclose(np.abs(tel.quat_wxyz), np.abs(snap.quat_wxyz), atol=0.01)
    assert tel.armed and tel.flight_mode == "OFFBOARD" and tel.in_air

    # Land: the fake switches to LAND, descends and disarms on touchdown.
    await autopilot.land()
    deadline = time.monotonic() + 30.0
    while fake.snapshot().armed and time.monotonic() < deadline:
        autopilot.set_position_velocity_ned(snap.pos_ned_m, np.zeros(3), 0.0)  # ignored outside OFFBOARD
        await asyncio.sleep(0.1)
    assert not fake.snapshot().armed
    assert fake.snapshot().pos_ned_m[2] > -0.05
    await asyncio.sleep(0.5)
    assert not autopilot.telemetry().armed
    assert fake.snapshot().outcome == "success"


async def test_offboard_refused_without_setpoint_stream(fake: FakePx4, autopilot: MavsdkAutopilot) -> None:
    await autopilot.wait_healthy(timeout_s=10.0)
    autopilot.offboard_prestream_s = 0.0  # ask at once: the fake, like PX4, wants > 1 s of stream
    with pytest.raises(AutopilotError) as info:
        await autopilot.start_offboard(NedSetpoint([0.0, 0.0, -1.0], 0.0))
    assert info.value.reason == "COMMAND_DENIED"
    assert fake.snapshot().mode.name == "HOLD"


async def test_denied_command_surfaces_as_autopilot_error(fake: FakePx4, autopilot: MavsdkAutopilot) -> None:
    await autopilot.wait_healthy(timeout_s=10.0)
    fake.set_faults(FaultConfig(reject_command_ids=(400,)))
    with pytest.raises(AutopilotError) as info:
        await autopilot.arm()
    assert info.value.reason == "COMMAND_DENIED"
    assert not fake.snapshot().armed


async def test_close_waits_for_command_in_flight_on_dead_link(fake: FakePx4) -> None:
    ap = MavsdkAutopilot(close_timeout_s=8.0)
    await asyncio.wait_for(ap.connect(fake.client_url, timeout_s=10.0), 20.0)
    await ap.wait_healthy(timeout_s=10.0)
    fake.set_faults(FaultConfig(link_drop_at_s=0.0, link_drop_s=1e9))
    arming = asyncio.ensure_future(ap.arm())
    await asyncio.sleep(0.2)
    t0 = time.monotonic()
    await asyncio.wait_for(ap.close(), 20.0)  # must not hang in destroy()
    assert time.monotonic() - t0 < 12.0
    with pytest.raises(AutopilotError) as info:
        await asyncio.wait_for(arming, 5.0)
    assert info.value.reason in ("TIMEOUT", "CONNECTION_ERROR", "NO_SYSTEM", "NOT_CONFIRMED")


async def test_connect_times_out_without_autopilot() -> None:
    ap = MavsdkAutopilot()
    # Nothing listens on this port: MAVSDK sends into the void and never hears a heartbeat.
    with pytest.raises(AutopilotError) as info:
        await asyncio.wait_for(ap.connect("udpout://127.0.0.1:9", timeout_s=0.5), 20.0)
    assert info.value.reason == "NO_AUTOPILOT"
    await ap.close()


async def test_fake_in_udpout_mode_reaches_mavsdk_listening() -> None:
    """PX4 SITL style: the fake sends to a MAVSDK that listens (udpin), as `uds sitl` does by default."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # MAVSDK binds it next; the window for another process to grab it is tiny
    with FakePx4(SimVehicle(paper_track(), seed=0), f"udpout://127.0.0.1:{port}") as fake:
        assert fake.client_url == f"udpin://127.0.0.1:{port}"
        ap = MavsdkAutopilot()
        try:
            await asyncio.wait_for(ap.connect(fake.client_url, timeout_s=10.0), 20.0)
            health = await ap.wait_healthy(timeout_s=10.0)
            assert health.armable and health.home_position_ok and health.global_position_ok
            tel = ap.telemetry()
            assert tel.flight_mode == "HOLD" and not tel.armed and tel.connected
        finally:
            await asyncio.wait_for(ap.close(), 20.0)


async def test_takeoff_offboard_stop_and_hold(fake: FakePx4, autopilot: MavsdkAutopilot) -> None:
    async def until(predicate: object, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not predicate():  # type: ignore[operator]
            assert time.monotonic() < end, "timed out"
            await asyncio.sleep(0.05)

    await autopilot.wait_healthy(timeout_s=10.0)
    await autopilot.arm()
    await autopilot.takeoff(3.0)  # sets MIS_TAKEOFF_ALT over the PARAM protocol, then NAV_TAKEOFF
    assert fake.vehicle.get_param("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
    await until(lambda: fake.snapshot().mode.name == "HOLD" and fake.snapshot().pos_ned_m[2] < -2.8, 15.0)
    await until(lambda: autopilot.telemetry().landed_state == "IN_AIR", 5.0)

    here = autopilot.telemetry().pos_ned_m
    await autopilot.start_offboard(NedSetpoint(here + np.array([1.0, 0.0, 0.0]), 0.0))
    assert autopilot.telemetry().flight_mode == "OFFBOARD"
    await until(lambda: abs(fake.snapshot().pos_ned_m[0] - (here[0] + 1.0)) < 0.1, 10.0)  # MAVSDK re-sends it
    await autopilot.stop_offboard()
    assert autopilot.telemetry().flight_mode == "HOLD"
    await autopilot.hold()
    await autopilot.land()
    await until(lambda: not fake.snapshot().armed, 20.0)
