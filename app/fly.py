"""`uds fly`: the configured flight, from a config file to a landed, disarmed vehicle and a flight log.

    cfg = load_config("systemd/uds.toml")
    result = run_fly(cfg)          # FlightResult; result.exit_code is the process's exit code

Bad input (config, course, weights, camera) raises before anything is armed: `ConfigError`,
`CourseError`, `PerceptionLoadError`/`ModelLoadError`, `CameraError` (the CLI prints one line and exits
2). Everything after that ends in a `FlightResult`: 0 when the vehicle landed and disarmed under the
program's control (course done, or SIGTERM/SIGINT), 3 when a fault ended the flight.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.assemble import build_core, load_models
from app.camera import CameraSourceConfig, open_camera
from app.config import FlyConfig
from app.course import Course, load_course
from app.flight import Flight, FlightResult
from app.flight_core import FlightCore
from app.flight_log import FlightLog
from app.pipeline import Selector
from models.perception import Perception


def log_path_for(cfg: FlyConfig, clock: Callable[[], float] = time.time) -> Path:
    """`<log.dir>/flight-YYYYmmdd-HHMMSS.jsonl` (UTC), never overwriting an earlier flight."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(clock()))
    folder = Path(cfg.log.dir)
    path = folder / f"flight-{stamp}.jsonl"
    k = 1
    while path.exists():
        path = folder / f"flight-{stamp}-{k}.jsonl"
        k += 1
    return path


async def fly_once(cfg: FlyConfig, course: Course, perception: Perception, selector: Selector, log: FlightLog,
                   stop: asyncio.Event | None = None,
                   priors: list[tuple[np.ndarray, float]] | None = None,
                   on_setpoint: Callable[[float], None] | None = None,
                   on_core: Callable[[FlightCore], None] | None = None) -> FlightResult:
    """Open the camera and the autopilot the config names, fly, close both. SIGINT/SIGTERM set `stop`."""
    from firmware_interface.mavsdk_link import MavsdkAutopilot

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    handled: list[signal.Signals] = []
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
            handled.append(sig)
    c = cfg.camera
    camera = await loop.run_in_executor(None, open_camera, CameraSourceConfig(
        c.source, c.width_px, c.height_px, c.fps, open_timeout_s=c.open_timeout_s))
    ap = MavsdkAutopilot(command_timeout_s=cfg.link.command_timeout_s)
    try:
        core = build_core(cfg, course, perception, selector, log, priors=priors)
        if on_core is not None:
            on_core(core)
        return await Flight(cfg, ap, camera, core, log, on_setpoint=on_setpoint).run(stop)
    finally:
        await ap.close()
        await loop.run_in_executor(None, camera.close)
        for sig in handled:
            loop.remove_signal_handler(sig)


def run_fly(cfg: FlyConfig, log_path: Path | None = None) -> tuple[FlightResult, Path]:
    """Load what the config names (raising on bad input), fly, and return the result and the log's path."""
    course = load_course(cfg.course.track)
    perception, selector = load_models(cfg)
    path = log_path or log_path_for(cfg)
    log = FlightLog(path)
    try:
        return asyncio.run(fly_once(cfg, course, perception, selector, log)), path
    finally:
        log.close()
