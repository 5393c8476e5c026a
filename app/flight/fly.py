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
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from app.core.mission import Phase, Reason
from app.core.pipeline import Selector
from app.flight.announcer import Announcer
from app.flight.assemble import build_core, check_fence, flight_settings, load_models
from app.flight.config import FlyConfig, camera_geometry
from app.flight.course import Course, load_course
from app.flight.flight_core import FlightCore
from app.flight.flight_log import FlightLog
from app.flight.program import Flight, FlightResult
from app.flight.recorder import FlightRecorder, recording_meta
from app.flight.signals import IGNORED_SIGNALS, SHUTDOWN_SIGNALS, Signals, unless_stopped
from firmware_interface.camera import CameraError, CameraSourceConfig, FrameSource, open_camera
from firmware_interface.sd_notify import ServiceManager, keep_alive, service_manager
from models.runtime.perception import Perception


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
                   on_core: Callable[[FlightCore], None] | None = None,
                   service: ServiceManager | None = None) -> FlightResult:
    """Open the camera and the autopilot the config names, fly, close both. The process's signals are
    handled for the whole call (`app.flight.signals.Signals`): SIGINT, SIGTERM, SIGHUP, SIGQUIT set `stop`.
    Under systemd (`Type=notify`) the service manager hears READY, what the program waits for, and watchdog
    pings while the program is healthy (`firmware_interface.sd_notify`)."""
    from firmware_interface.mavsdk_link import MavsdkAutopilot

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    signals = Signals(stop, log)
    service = service or service_manager()
    flights: list[Flight] = []
    pinger = asyncio.create_task(keep_alive(service, lambda: all(f.healthy() for f in flights)),
                                 name="uds-service-watchdog")
    if threading.current_thread() is threading.main_thread():
        signals.install(loop)
    try:
        service.status("opening the camera")
        c = cfg.camera
        pool = ThreadPoolExecutor(1, thread_name_prefix="uds-camera-open")
        opening = pool.submit(_open_camera_waiting, CameraSourceConfig(
            c.source, c.width_px, c.height_px, c.fps, open_timeout_s=c.open_timeout_s,
            geometry=camera_geometry(c)), c.wait_s, service, stop)
        pool.shutdown(wait=False)
        opened, camera = await unless_stopped(stop, asyncio.wrap_future(opening))
        if not opened:  # stopped while the camera opens: close it once it has, never fly
            def close_when_open(f: Future[Any]) -> None:
                if not f.cancelled() and f.exception() is None:
                    f.result().close()

            opening.add_done_callback(close_when_open)  # the thread's own future: it still completes
            detail = "stopped while opening the camera"
            log.write("end", time.monotonic(), phase=Phase.PREFLIGHT, reason=Reason.SHUTDOWN, detail=detail,
                      exit_code=0, ticks=0)
            return FlightResult(0, Phase.PREFLIGHT, Reason.SHUTDOWN, detail)
        try:
            async with MavsdkAutopilot(command_timeout_s=cfg.link.command_timeout_s) as ap:
                core = build_core(cfg, course, perception, selector, log, priors=priors)
                log.listen(Announcer(ap, len(core.pipeline.priors)))
                if on_core is not None:
                    on_core(core)
                recorder = FlightRecorder(log.path.with_suffix(".rec"), recording_meta(
                    cfg, core.pipeline.priors, getattr(perception, "meta", None), cfg.planner.name)) \
                    if cfg.log.record and log.path is not None else None
                flight = Flight(flight_settings(cfg), ap, camera, core, log, on_setpoint=on_setpoint,
                                signals=signals, service=service, recorder=recorder)
                flights.append(flight)
                return await flight.run(stop)
        finally:  # after the autopilot's link is closed; closing the camera joins its reader thread
            await loop.run_in_executor(None, camera.close)
    finally:
        service.stopping()
        pinger.cancel()
        await asyncio.gather(pinger, return_exceptions=True)
        signals.uninstall(loop)


CAMERA_RETRY_S = 2.0  # waiting for the camera (`camera.wait_s`): between attempts to open it


def _open_camera_waiting(cfg: CameraSourceConfig, wait_s: float, service: ServiceManager,
                         stop: asyncio.Event) -> FrameSource:
    """Open the camera; with `wait_s` > 0 keep trying that long (a service started before the camera's
    driver), saying so to the service manager. The last failure is raised."""
    end = time.monotonic() + wait_s
    while True:
        try:
            return open_camera(cfg)
        except CameraError as exc:
            if stop.is_set() or time.monotonic() + CAMERA_RETRY_S > end:
                raise
            service.status(f"waiting for the camera {cfg.source}: {exc}")
            time.sleep(CAMERA_RETRY_S)


def run_fly(cfg: FlyConfig, log_path: Path | None = None) -> tuple[FlightResult, Path]:
    """Load what the config names (raising on bad input), fly, and return the result and the log's path.

    From the first line the process's signals are held: a stop signal while the models load is
    remembered and ends the flight before it starts (with its log record), the ignored ones are ignored."""
    early: list[str] = []
    previous = _hold_signals(early) if threading.current_thread() is threading.main_thread() else {}
    try:
        course = load_course(cfg.course.track)
        check_fence(cfg, course)
        perception, selector = load_models(cfg)
        path = log_path or log_path_for(cfg)
        log = FlightLog(path)

        async def main() -> FlightResult:
            stop = asyncio.Event()
            if early:
                log.write("safety", time.monotonic(), event="signal", signal=early[0],
                          detail="received while loading: stop before the flight")
                stop.set()
            return await fly_once(cfg, course, perception, selector, log, stop)

        try:
            return asyncio.run(main()), path
        finally:
            log.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _hold_signals(early: list[str]) -> dict[signal.Signals, Any]:
    def remember(signum: int, _frame: Any) -> None:
        early.append(signal.Signals(signum).name)

    previous: dict[signal.Signals, Any] = {}
    for sig in SHUTDOWN_SIGNALS:
        previous[sig] = signal.signal(sig, remember)
    for sig in IGNORED_SIGNALS:
        previous[sig] = signal.signal(sig, signal.SIG_IGN)
    return previous
