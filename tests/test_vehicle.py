"""The simulated vehicle: PX4 commander rules, failsafe, and a scripted flight in-process."""

import math

import numpy as np
import pytest

from sim_bridge.flights.scripted_pilot import ScriptedPilot
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.dynamics import GRAVITY_M_S2, QuadParams
from sim_bridge.world.tracks import Gate, StartPose, Track, paper_track, random_track
from sim_bridge.world.vehicle import FlightMode, LandedState, SimVehicle, WindConfig


def hover_sp(alt_m: float = 2.0) -> Setpoint:
    return Setpoint(pos_ned_m=np.array([0.0, 0.0, -alt_m]), yaw_rad=0.0)


def stream(v: SimVehicle, sp: Setpoint, seconds: float, rate_hz: float = 20.0) -> None:
    for _ in range(int(seconds * rate_hz)):
        v.offboard_setpoint(sp)
        v.advance(1.0 / rate_hz)


def test_parameters_match_the_paper_drone() -> None:
    p = QuadParams()
    assert 1.4 <= p.mass_kg <= 1.6
    assert 2.4 <= p.thrust_to_weight <= 2.6


def test_offboard_refused_without_a_stream_then_accepted() -> None:
    v = SimVehicle(paper_track())
    assert not v.set_mode(FlightMode.OFFBOARD).accepted
    stream(v, hover_sp(), 0.8)
    assert not v.set_mode(FlightMode.OFFBOARD).accepted, "needs > 1 s of stream"
    stream(v, hover_sp(), 0.5)
    assert v.set_mode(FlightMode.OFFBOARD).accepted
    assert v.arm().accepted
    stream(v, hover_sp(), 6.0)
    assert v.landed_state is LandedState.IN_AIR
    assert np.allclose(v.state.pos_ned_m, [0, 0, -2.0], atol=0.05)


def test_slow_stream_is_not_a_stream() -> None:
    v = SimVehicle(paper_track())
    stream(v, hover_sp(), 3.0, rate_hz=1.5)
    assert not v.set_mode(FlightMode.OFFBOARD).accepted


def test_offboard_loss_holds_then_lands_and_disarms() -> None:
    v = SimVehicle(paper_track())
    v.set_param("COM_FAIL_ACT_T", 2.0)
    stream(v, hover_sp(), 1.2)
    v.set_mode(FlightMode.OFFBOARD)
    v.arm()
    stream(v, hover_sp(), 5.0)
    t_stop = v.t_s
    v.advance(0.9)
    assert v.mode is FlightMode.OFFBOARD
    v.advance(0.2)
    assert v.mode is FlightMode.HOLD
    assert any(e.kind == "failsafe" for e in v.events)
    v.advance(1.9)
    assert v.mode is FlightMode.LAND
    v.advance(6.0)
    assert not v.armed and v.landed_state is LandedState.ON_GROUND
    assert v.outcome == "failsafe"
    assert v.t_s - t_stop < 10.0


def test_takeoff_hold_land() -> None:
    v = SimVehicle(paper_track())
    assert not v.takeoff().accepted  # not armed
    assert v.arm().accepted
    assert v.takeoff(3.0).accepted
    v.advance(5.0)
    assert v.mode is FlightMode.HOLD
    assert math.isclose(-v.state.pos_ned_m[2], 3.0, abs_tol=0.15)
    assert not v.disarm().accepted  # in air
    v.land()
    v.advance(7.0)
    assert not v.armed and v.state.on_ground


def test_hover_thrust_is_weight() -> None:
    v = SimVehicle(paper_track())
    stream(v, hover_sp(), 1.2)
    v.set_mode(FlightMode.OFFBOARD)
    v.arm()
    stream(v, hover_sp(), 6.0)
    assert math.isclose(v.state.thrust_n, v.params.mass_kg * GRAVITY_M_S2, rel_tol=0.02)


@pytest.mark.parametrize("track", [paper_track(), random_track(3)], ids=["paper", "random3"])
def test_scripted_pilot_flies_the_course(track: Track) -> None:
    v = SimVehicle(track)
    pilot = ScriptedPilot(track)
    stream(v, pilot.setpoint(0.0), 1.2)
    assert v.set_mode(FlightMode.OFFBOARD).accepted and v.arm().accepted
    t0 = v.t_s
    while v.t_s - t0 < pilot.duration_s + 2 and v.outcome is None:
        stream(v, pilot.setpoint(v.t_s - t0), 0.05)
    assert v.outcome == "success", v.events
    assert v.gates_passed == v.gates_total
    assert v.lap_time_s is not None and v.lap_time_s > 0


def test_flying_into_a_frame_bar_crashes() -> None:
    gate = Gate((6.0, 0.0, -2.0), 0.0)
    track = Track("bar", (gate,), StartPose((0.0, 0.0, 0.0), 0.0))
    v = SimVehicle(track)
    # Aim at the left bar: y = −0.875 m in the gate frame.
    sp = Setpoint(pos_ned_m=np.array([0.0, -0.875, -2.0]), yaw_rad=0.0)
    stream(v, sp, 1.2)
    v.set_mode(FlightMode.OFFBOARD)
    v.arm()
    stream(v, sp, 5.0)
    stream(v, Setpoint(pos_ned_m=np.array([10.0, -0.875, -2.0]), yaw_rad=0.0), 8.0)
    assert v.outcome == "gate_collision"
    assert not v.armed
    v.advance(3.0)
    assert v.state.on_ground


def test_descending_into_the_ground_mid_race_is_a_ground_crash() -> None:
    v = SimVehicle(paper_track())
    stream(v, hover_sp(), 1.2)
    v.set_mode(FlightMode.OFFBOARD)
    v.arm()
    stream(v, hover_sp(), 4.0)
    stream(v, Setpoint(vel_ned_m_s=np.array([0.0, 0.0, 1.5])), 4.0)
    assert v.outcome == "ground"


def test_wind_is_seeded() -> None:
    def drift(seed: int) -> np.ndarray:
        v = SimVehicle(paper_track(), seed=seed, wind=WindConfig((1.0, 0.0, 0.0), 1.0, 1.0))
        stream(v, hover_sp(), 1.2)
        v.set_mode(FlightMode.OFFBOARD)
        v.arm()
        stream(v, hover_sp(), 4.0)
        return v.state.pos_ned_m.copy()

    assert np.array_equal(drift(1), drift(1))
    assert not np.array_equal(drift(1), drift(2))


def test_physics_rate_floor() -> None:
    with pytest.raises(ValueError):
        SimVehicle(paper_track(), physics_hz=100.0)
