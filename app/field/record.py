"""`uds record --config FILE`: record the camera and the telemetry while a pilot flies; never command.

For fine-tuning DroNet on a user's own course: the pilot flies the course slowly under position control,
this program records what the camera saw and where the vehicle was (the recording folder `--record`
writes, so `uds label recording` labels it), and it sends the autopilot nothing: it does not arm, switch
modes or stream setpoints. It connects, opens the camera (mapped through the config's lens and mount, as
in flight), and then, until `--seconds` pass or SIGINT/SIGTERM:

- at the perception rate (`[planner] tick_hz`, 15 Hz) the newest frame and the telemetry read with it;
- at the setpoint rate (`[planner] setpoint_hz`, 50 Hz) the telemetry.

The frames are written by the recorder's background thread (lossless PNG); a slow disk drops frames and
counts them, it never blocks the loop.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from app.core.results import Result
from app.flight.config import FlyConfig, camera_geometry
from app.flight.recorder import FlightRecorder, recording_meta
from firmware_interface.camera import CameraSourceConfig, FrameSource, open_camera

PHASE = "manual"  # the phase recorded with every tick: the pilot flies


@dataclass(frozen=True)
class RecordResult(Result):
    recording: str
    seconds: float
    ticks: int
    frames_written: int
    frames_dropped: int
    telemetry_samples: int
    ended: str  # "time", "signal" or "stopped"


async def record_manual(cfg: FlyConfig, out: Path, seconds: float | None = None,
                        stop: asyncio.Event | None = None) -> RecordResult:
    """Record until `seconds` pass or `stop` is set (SIGINT/SIGTERM set it when run on the main thread)."""
    from firmware_interface.mavsdk_link import MavsdkAutopilot

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    ended = "stopped"
    signalled: list[str] = []
    handled: list[signal.Signals] = []

    def on_signal(sig: signal.Signals) -> None:
        signalled.append(sig.name)
        stop.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal, sig)
            handled.append(sig)
    c = cfg.camera
    camera: FrameSource = await loop.run_in_executor(None, open_camera, CameraSourceConfig(
        c.source, c.width_px, c.height_px, c.fps, open_timeout_s=c.open_timeout_s, geometry=camera_geometry(c)))
    recorder = FlightRecorder(out, recording_meta(cfg, [], None, PHASE))
    ticks = steps = 0
    try:
        async with MavsdkAutopilot(command_timeout_s=cfg.link.command_timeout_s) as ap:
            await ap.connect(cfg.link.url, timeout_s=cfg.link.connect_timeout_s)
            t0 = time.monotonic()
            step_s, tick_s = 1.0 / cfg.planner.setpoint_hz, 1.0 / cfg.planner.tick_hz
            next_tick = t0
            frame = None
            while not stop.is_set():
                now = time.monotonic()
                if seconds is not None and now - t0 >= seconds:
                    ended = "time"
                    break
                tel = ap.telemetry()
                recorder.step(now, tel)
                steps += 1
                if now >= next_tick:
                    frame = camera.read_latest() or frame
                    recorder.tick(now, PHASE, frame, tel)
                    ticks += 1
                    next_tick += tick_s * max(1, int((now - next_tick) / tick_s) + 1)
                try:
                    await asyncio.wait_for(stop.wait(), timeout=max(0.0, step_s - (time.monotonic() - now)))
                except asyncio.TimeoutError:
                    pass
            duration = time.monotonic() - t0
    finally:
        recorder.close()
        await loop.run_in_executor(None, camera.close)
        for handled_sig in handled:
            loop.remove_signal_handler(handled_sig)
    if signalled:
        ended = "signal"
    return RecordResult(str(out), round(duration, 2), ticks, recorder.frames_written, recorder.frames_dropped,
                        steps, ended)
