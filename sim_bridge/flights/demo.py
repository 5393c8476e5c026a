"""The simulator's own demo race: the scripted pilot (it knows the true gates) flies a course.

`uds sim --planner scripted` runs it. With `--transport mavlink` the fake PX4
runs in real time in a background thread and the pilot flies it through the
real MAVSDK binding over loopback UDP (connect, health, arm, > 1 s of
setpoints, offboard, the course, land, disarm on touchdown) while the
simulated camera streams on MJPEG. With `--transport lockstep` the same pilot
flies the in-process link as fast as the CPU allows. Gate passes are the
simulator referee's, printed as they happen. `uds sim --planner uds` puts the
flight program in the pilot's seat instead.
"""

from __future__ import annotations

import asyncio
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from firmware_interface.protocol import NedSetpoint
from sim_bridge.flights.scripted_pilot import ScriptedPilot
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.race_result import SimResult
from sim_bridge.world.referee import Outcome
from sim_bridge.world.tracks import Track, load_track
from sim_bridge.world.vehicle import SimVehicle, VehicleEvent

SETPOINT_HZ = 20.0


def _printer(verbose: bool) -> Callable[[VehicleEvent], None]:
    def show(ev: VehicleEvent) -> None:
        if not verbose:
            return
        if ev.kind == "gate_passed":
            print(f"[sim {ev.t_s:6.2f} s] passed {ev.detail}", flush=True)
        elif ev.kind in ("success", "gate_collision", "missed_gate", "ground", "geofence", "timeout", "failsafe"):
            print(f"[sim {ev.t_s:6.2f} s] result: {ev.kind} {ev.detail}".rstrip(), flush=True)

    return show


def _initial(sp: Setpoint) -> NedSetpoint:
    return NedSetpoint(sp.pos_ned_m, sp.yaw_rad or 0.0, sp.vel_ned_m_s if sp.vel_ned_m_s is not None else np.zeros(3))


def run_demo(track: str = "paper", seed: int = 1_000_000, noise: str = "paper", transport: str = "lockstep",
             verbose: bool = True) -> SimResult:
    course = load_track(track)
    if transport == "lockstep":
        return replace(_run_lockstep(course, seed, noise, verbose), planner="scripted", seed=seed, noise=noise,
                       track=course.name, transport=transport)
    if transport == "mavlink":
        return replace(asyncio.run(_run_mavlink(course, seed, noise, verbose)), planner="scripted", seed=seed,
                       noise=noise, track=course.name, transport=transport)
    raise ValueError(f"transport {transport!r}: expected lockstep or mavlink")


def _run_lockstep(course: Track, seed: int, noise: str, verbose: bool) -> SimResult:
    from sim_bridge.world.lockstep import LockstepConfig, LockstepSim

    t_wall = time.perf_counter()
    sim = LockstepSim(LockstepConfig(course, seed=seed, noise=noise))
    pilot = ScriptedPilot(course)
    show = _printer(verbose)
    seen = 0
    sim.start_offboard(_initial(pilot.setpoint(0.0)))
    sim.arm()
    t0 = sim.t_s
    while sim.vehicle.outcome is None:
        sim.set_setpoint(pilot.setpoint(sim.t_s - t0))
        sim.step(1.0 / SETPOINT_HZ)
        for ev in sim.vehicle.events[seen:]:
            show(ev)
        seen = len(sim.vehicle.events)
    sim.land()
    for _ in range(200):
        if not sim.vehicle.armed:
            break
        sim.step(0.1)
    return sim.result(time.perf_counter() - t_wall, {"scripted": 1.0})


async def _run_mavlink(course: Track, seed: int, noise: str, verbose: bool) -> SimResult:
    from firmware_interface.mavsdk_link import MavsdkAutopilot
    from sim_bridge.px4.camera_stream import MjpegStreamServer
    from sim_bridge.px4.fake_px4 import FakePx4
    from sim_bridge.world.camera_sim import SimCamera

    t_wall = time.perf_counter()
    vehicle = SimVehicle(course, seed=seed)
    camera = SimCamera(vehicle, seed, noise)
    stream = MjpegStreamServer(port=0).start()
    fake = FakePx4(vehicle, "udpin://127.0.0.1:0").open()
    fake.on_tick(lambda _now, _v: stream.publish(camera.capture().image_rgb, vehicle.t_s), 1.0 / 30.0)
    stop = threading.Event()
    thread = threading.Thread(target=fake.run_forever, args=(stop,), name="fake-px4", daemon=True)
    thread.start()
    show = _printer(verbose)
    if verbose:
        print(f"fake PX4 on {fake.bound_url}, camera on {stream.url}", flush=True)
    pilot = ScriptedPilot(course)
    try:
        async with MavsdkAutopilot() as ap:
            await ap.connect(fake.client_url, timeout_s=10.0)
            await ap.wait_healthy(timeout_s=10.0)
            await ap.arm()
            await ap.start_offboard(_initial(pilot.setpoint(0.0)))
            if verbose:
                print("armed, offboard: flying the course", flush=True)
            t0 = time.monotonic()
            seen = 0
            period = 1.0 / SETPOINT_HZ
            next_t = t0
            while fake.snapshot().outcome is None and time.monotonic() - t0 < course_time_limit(pilot):
                sp = pilot.setpoint(time.monotonic() - t0)
                ap.set_position_velocity_acceleration_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2,
                                                          sp.yaw_rad or 0.0)
                events = vehicle.events[seen:]  # append-only list: a slice is a consistent snapshot
                for ev in events:
                    show(ev)
                seen += len(events)
                next_t += period
                await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            for ev in vehicle.events[seen:]:
                show(ev)
            await ap.land()
            deadline = time.monotonic() + 20.0
            while ap.telemetry().armed and time.monotonic() < deadline:
                await asyncio.sleep(0.1)
            if verbose:
                print(f"landed, {'disarmed' if not ap.telemetry().armed else 'still armed'}", flush=True)
    finally:
        stop.set()
        thread.join(timeout=5.0)
        fake.close()
        stream.close()
    snap = fake.snapshot()
    return SimResult(success=snap.outcome is Outcome.SUCCESS, lap_time_s=vehicle.lap_time_s,
                     gates_passed=snap.gates_passed, gates_total=snap.gates_total,
                     crash=None if snap.outcome in (None, Outcome.SUCCESS) else str(snap.outcome),
                     planner_share={"scripted": 1.0}, sim_time_s=snap.t_s, wall_time_s=time.perf_counter() - t_wall)


def course_time_limit(pilot: ScriptedPilot) -> float:
    return pilot.duration_s + 15.0


if __name__ == "__main__":  # pragma: no cover
    print(run_demo(transport=sys.argv[1] if len(sys.argv) > 1 else "lockstep").to_json())
