"""`uds sim --transport mavlink`: the whole flight program, in real time, against the fake PX4.

The fake PX4 runs in a background thread on an ephemeral loopback port, the simulated camera streams
MJPEG over HTTP, and the flight program (`app.flight.fly.fly_once`: the asyncio shell, MAVSDK, OpenCV, the
learned perception, the switcher) flies it exactly as it flies a drone: it knows only the link URL, the
camera URL and the organisers' approximate gates. The referee scores the flight. When it calls a crash
or a miss the race is over, and the harness asks the program to stop (as SIGTERM would): hold, land,
disarm.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from app.core.pipeline import Selector
from app.flight.config import FlyConfig
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog, planner_share
from app.flight.fly import fly_once
from app.flight.program import FlightResult
from models.runtime.perception import Perception
from sim_bridge.flights.race import RESULT_EVENTS, SimResult, crash_of
from sim_bridge.px4.camera_stream import StreamedCamera
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.px4.mavlink_io import NO_FAULTS, FaultConfig
from sim_bridge.world.tracks import Track, approximate_gates
from sim_bridge.world.vehicle import SimVehicle


async def _watch(fake: FakePx4, vehicle: SimVehicle, stop: asyncio.Event, verbose: bool) -> None:
    seen = 0
    while True:
        events = vehicle.events[seen:]  # append-only: a slice is a consistent snapshot
        seen += len(events)
        for ev in events:
            if verbose and (ev.kind == "gate_passed" or ev.kind in RESULT_EVENTS):
                print(f"[sim {ev.t_s:6.2f} s] {ev.kind} {ev.detail}".rstrip(), flush=True)
        outcome = fake.snapshot().outcome
        if outcome is not None and outcome != "success":
            stop.set()  # the race is over: the program holds, lands and disarms
        await asyncio.sleep(0.05)


def fly_mavlink(track: Track, cfg: FlyConfig, perception: Perception, selector: Selector, seed: int, noise: str,
                faults: FaultConfig = NO_FAULTS, log_path: Path | None = None, verbose: bool = False,
                stop_after_s: float | None = None, camera_drop_at_s: float | None = None,
                camera_fault: tuple[str, float] | None = None,
                on_fake: Callable[[FakePx4], None] | None = None,
                on_setpoint: Callable[[float], None] | None = None,
                on_core: Callable[[FlightCore], None] | None = None) -> SimResult:
    """One real-time race over MAVLink.

    Test hooks: `stop_after_s` asks the program to stop after that many seconds (what SIGTERM does);
    `camera_drop_at_s` shuts the camera stream down then (the camera disappears); `camera_fault` = (kind,
    at_s) makes the camera lie from then on (`StreamedCamera.FAULTS`); `on_fake(fake)` runs once
    the fake PX4 is up (e.g. to add `on_tick` probes); `on_setpoint(t)` gets the monotonic send time of every
    setpoint the program streams."""
    t_wall = time.perf_counter()
    vehicle = SimVehicle(track, seed=seed, time_limit_s=cfg.mission.time_limit_s + 30.0)
    fake = FakePx4(vehicle, "udpin://127.0.0.1:0", faults).open()
    camera = StreamedCamera(fake, 0, noise, seed, camera_hz=cfg.camera.fps,
                            fault=None if camera_fault is None else camera_fault[0],
                            fault_at_s=math.inf if camera_fault is None else camera_fault[1])
    closed = threading.Event()

    def close_camera() -> None:
        if not closed.is_set():
            closed.set()
            camera.close()

    halt = threading.Event()
    thread = threading.Thread(target=fake.run_forever, args=(halt,), name="fake-px4", daemon=True)
    thread.start()
    cfg = replace(cfg, link=replace(cfg.link, url=fake.client_url),
                  camera=replace(cfg.camera, source=camera.url))
    log = FlightLog(log_path, keep=True)
    if on_fake is not None:
        on_fake(fake)
    if verbose:
        print(f"fake PX4 on {fake.bound_url}, camera on {camera.url}", flush=True)

    async def main() -> FlightResult:
        stop = asyncio.Event()
        watcher = asyncio.create_task(_watch(fake, vehicle, stop, verbose))
        timer = None
        loop = asyncio.get_running_loop()
        if stop_after_s is not None:
            timer = loop.call_later(stop_after_s, stop.set)
        if camera_drop_at_s is not None:
            loop.call_later(camera_drop_at_s, close_camera)
        try:
            return await fly_once(cfg, track, perception, selector, log, stop,
                                  priors=approximate_gates(track, seed), on_setpoint=on_setpoint, on_core=on_core)
        finally:
            if timer is not None:
                timer.cancel()
            watcher.cancel()
            await asyncio.gather(watcher, return_exceptions=True)

    try:
        result = asyncio.run(main())
    finally:
        log.close()
        halt.set()
        thread.join(timeout=5.0)
        close_camera()
        fake.close()
    snap = fake.snapshot()
    outcome = snap.outcome
    ended = None if result.reason is None else result.reason.value
    crash = crash_of(outcome, ended)
    return SimResult(
        success=outcome == "success", lap_time_s=vehicle.lap_time_s, gates_passed=snap.gates_passed,
        gates_total=snap.gates_total, crash=crash, planner_share=planner_share(log.records),
        sim_time_s=snap.t_s, wall_time_s=time.perf_counter() - t_wall, ended=ended,
        exit_code=result.exit_code,
        extra={"phase": result.phase.value, "detail": result.detail,
               "final_mode": snap.mode.name, "armed_at_end": snap.armed,
               "log": None if log_path is None else str(log_path)})
