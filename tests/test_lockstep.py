"""The lock-step link: deterministic per seed, camera at 30 Hz, MAVSDK-like setpoint re-sending."""

import numpy as np
import pytest

from firmware_interface.protocol import AutopilotError, NedSetpoint
from sim_bridge.flights.scripted_pilot import ScriptedPilot
from sim_bridge.world.lockstep import LockstepAutopilot, LockstepConfig, LockstepSim
from sim_bridge.world.tracks import paper_track, random_track


def fly(seed: int, seconds: float, noise: str = "paper", track=None) -> tuple[LockstepSim, list]:
    course = track or paper_track()
    sim = LockstepSim(LockstepConfig(course, seed=seed, noise=noise, distractors=2))
    pilot = ScriptedPilot(course)
    first = pilot.setpoint(0.0)
    frames = sim.start_offboard(NedSetpoint(first.pos_ned_m, first.yaw_rad, first.vel_ned_m_s))
    sim.arm()
    t0 = sim.t_s
    while sim.t_s - t0 < seconds:
        sim.set_setpoint(pilot.setpoint(sim.t_s - t0))
        frames += sim.step(1 / 15)
    return sim, frames


@pytest.mark.slow
def test_same_seed_same_flight_and_pixels() -> None:
    a, fa = fly(11, 3.0)
    b, fb = fly(11, 3.0)
    assert np.array_equal(a.vehicle.state.pos_ned_m, b.vehicle.state.pos_ned_m)
    assert len(fa) == len(fb)
    assert all(np.array_equal(x.image_rgb, y.image_rgb) for x, y in zip(fa, fb, strict=True))
    c, fc = fly(12, 3.0)
    assert not np.array_equal(fa[-1].image_rgb, fc[-1].image_rgb)


def test_camera_rate_and_ground_truth() -> None:
    sim, frames = fly(3, 4.0, noise="none")
    duration = sim.t_s
    assert abs(len(frames) - 30.0 * duration) <= 2
    ts = np.array([f.t_s for f in frames])
    assert np.allclose(np.diff(ts), 1 / 30, atol=sim.vehicle.dt_s + 1e-9)
    last = frames[-1]
    assert last.image_rgb.shape == (200, 200, 3) and last.image_rgb.dtype == np.uint8
    assert last.gate_pose is not None and last.next_gate_index == sim.vehicle.next_gate_index
    r, theta, psi, _ = last.gate_pose
    assert 0.0 < r < 10 and 0 < theta < np.pi and -np.pi <= psi <= np.pi


@pytest.mark.slow
def test_scripted_flight_succeeds_on_a_random_course() -> None:
    course = random_track(5)
    pilot = ScriptedPilot(course)
    sim, _ = fly(5, pilot.duration_s + 1.0, track=course)
    assert sim.vehicle.outcome == "success"
    res = sim.result(1.0, {"scripted": 1.0}).to_json()
    assert set(res) >= {"success", "lap_time_s", "gates_passed", "gates_total", "crash", "planner_share",
                        "sim_time_s", "wall_time_s"}
    assert res["success"] and res["crash"] is None and res["gates_passed"] == res["gates_total"]


@pytest.mark.slow
def test_last_setpoint_is_resent_like_mavsdk() -> None:
    sim, _ = fly(1, 2.0)
    sim.step(3.0)  # the "planner" stalls: the stale setpoint keeps the vehicle in OFFBOARD
    assert sim.vehicle.mode.name == "OFFBOARD"
    sim.stop_offboard()
    assert sim.vehicle.mode.name == "HOLD"
    sim.step(2.0)
    assert sim.vehicle.mode.name == "HOLD"


def test_offboard_without_arming_checks_reports_denial() -> None:
    sim = LockstepSim(LockstepConfig(paper_track(), render=False))
    with pytest.raises(AutopilotError) as err:
        sim.takeoff(2.0)
    assert err.value.reason == "COMMAND_DENIED"


async def test_async_adapter_flies_takeoff_and_land() -> None:
    sim = LockstepSim(LockstepConfig(paper_track(), render=False))
    ap = LockstepAutopilot(sim)
    await ap.connect()
    assert (await ap.wait_healthy()).armable
    await ap.arm()
    await ap.takeoff(2.0)
    sim.step(4.0)
    assert ap.telemetry().in_air and abs(ap.telemetry().pos_ned_m[2] + 2.0) < 0.15
    await ap.land()
    sim.step(6.0)
    assert not ap.telemetry().armed
    await ap.close()
