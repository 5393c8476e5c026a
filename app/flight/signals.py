"""The process's signals for a whole `uds fly`, the start trigger, and racing a wait against the stop."""

from __future__ import annotations

import asyncio
import contextlib
import math
import re
import signal
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.core.files import excerpt
from app.core.modes import NamedEnum
from app.flight.flight_log import FlightLog
from firmware_interface.protocol import Autopilot, GroundLink, VehicleTelemetry

# Signals that end the flight the way SIGTERM does (hold, land, disarm, exit 0), and signals that are
# ignored (logged) because their default action would kill or stop the process mid-flight. SIGUSR1 starts
# the flight when it is the configured start trigger and is ignored otherwise, and after the start.
SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
IGNORED_SIGNALS = (signal.SIGUSR1, signal.SIGUSR2, signal.SIGALRM, signal.SIGTSTP, signal.SIGTTIN, signal.SIGTTOU)


class Signals:
    """The process's signals for a whole `uds fly`: installed once on the event loop (main thread only), so
    that no signal's default action can kill the process between phases. Each one is logged."""

    def __init__(self, stop: asyncio.Event, log: FlightLog, clock: Callable[[], float] = time.monotonic) -> None:
        self.stop = stop
        self.log = log
        self.clock = clock
        self.started = asyncio.Event()
        self.accept_start = False  # SIGUSR1 is the start trigger and the flight waits for it
        self.received: list[str] = []
        self._installed: list[signal.Signals] = []

    def install(self, loop: asyncio.AbstractEventLoop) -> None:
        for sig in SHUTDOWN_SIGNALS + IGNORED_SIGNALS:
            loop.add_signal_handler(sig, self.on_signal, sig)
            self._installed.append(sig)

    def uninstall(self, loop: asyncio.AbstractEventLoop) -> None:
        for sig in self._installed:
            loop.remove_signal_handler(sig)
        self._installed.clear()

    def on_signal(self, sig: signal.Signals) -> None:
        name = signal.Signals(sig).name
        self.received.append(name)
        if sig in SHUTDOWN_SIGNALS:
            self.log.write("safety", self.clock(), event="signal", signal=name, detail="stop: hold, land, disarm")
            self.stop.set()
        elif sig == signal.SIGUSR1 and self.accept_start:
            self.log.write("safety", self.clock(), event="signal", signal=name, detail="start trigger")
            self.started.set()
        else:
            self.log.write("safety", self.clock(), event="signal_ignored", signal=name)


class StartKind(NamedEnum):
    IMMEDIATELY = "immediately"
    SIGUSR1 = "sigusr1"
    FILE = "file"  # starts when the file exists
    RC = "rc"  # an RC switch: a channel above a PWM threshold, held for RC_HOLD_S
    GCS = "gcs"  # MAV_CMD_USER_1 from the ground station


RC_HOLD_S = 0.5  # the RC switch must stay high this long to start
RC_LOSS_S = 1.0  # RC_CHANNELS older than this: the switch's position is unknown
RC_CHANNELS = 18


@dataclass(frozen=True)
class StartTrigger:
    """When the flight starts, once connected and healthy: the config's `start`."""

    kind: StartKind
    path: Path | None = None  # FILE: the file whose appearance starts the flight
    rc_channel: int = 0  # RC: the switch's channel (1-based) ...
    rc_above_us: int = 0  # ... and the PWM above which it is "on"

    def describe(self) -> str:
        """What a person does to start the flight, in a few words."""
        if self.kind is StartKind.FILE:
            return f"touch {self.path}"
        if self.kind is StartKind.RC:
            return f"RC channel {self.rc_channel} above {self.rc_above_us} us"
        if self.kind is StartKind.GCS:
            return "ground station: MAV_CMD_USER_1"
        return self.kind.value

    def rc_on(self, tel: VehicleTelemetry, now_s: float) -> bool | None:
        """The RC switch's position: True (on), False (off), None (no fresh RC_CHANNELS, or no such channel)."""
        if self.kind is not StartKind.RC or not now_s - tel.rc_t_s <= RC_LOSS_S:
            return None
        if len(tel.rc_us) < self.rc_channel or tel.rc_us[self.rc_channel - 1] <= 0:
            return None
        return tel.rc_us[self.rc_channel - 1] > self.rc_above_us

    @classmethod
    def parse(cls, text: str) -> StartTrigger:
        """`immediately`, `sigusr1`, `file:PATH`, `rc:CHANNEL>PWM` or `gcs`; ValueError otherwise."""
        if text.startswith("file:") and len(text) > 5:
            return cls(StartKind.FILE, Path(text[5:]))
        if text in (StartKind.IMMEDIATELY.value, StartKind.SIGUSR1.value, StartKind.GCS.value):
            return cls(StartKind(text))
        m = re.fullmatch(r"rc:(\d{1,2})>(\d{3,4})", text)
        if m and 1 <= int(m.group(1)) <= RC_CHANNELS and 900 <= int(m.group(2)) <= 2100:
            return cls(StartKind.RC, rc_channel=int(m.group(1)), rc_above_us=int(m.group(2)))
        raise ValueError(f"{excerpt(text)} is not one of immediately, sigusr1, file:PATH, rc:CHANNEL>PWM "
                         "(channel 1-18, PWM 900-2100 us), gcs")


async def wait_for_start(trigger: StartTrigger, stop: asyncio.Event, poll_s: float = 0.2,
                         signals: Signals | None = None, autopilot: Autopilot | None = None,
                         clock: Callable[[], float] = time.monotonic) -> bool:
    """True once the start trigger fires, False if `stop` is set first. `sigusr1` needs `signals`; `rc` and
    `gcs` need the autopilot (and `gcs` one that is a `GroundLink`).

    The RC switch must be seen off first, then on for RC_HOLD_S: a switch left on (or a program restarted
    with it on) never starts a flight. The ground station's command counts only when it arrives after this
    call began."""
    if trigger.kind is StartKind.IMMEDIATELY:
        return not stop.is_set()
    fired = asyncio.Event() if signals is None else signals.started
    if signals is not None and trigger.kind is StartKind.SIGUSR1:
        signals.accept_start = True
    if trigger.kind in (StartKind.RC, StartKind.GCS):
        poll_s = min(poll_s, 0.05)
    link = autopilot if isinstance(autopilot, GroundLink) else None
    if trigger.kind is StartKind.GCS and link is None:
        raise ValueError("the gcs start trigger needs a link to the ground station")
    if trigger.kind is StartKind.RC and autopilot is None:
        raise ValueError("the rc start trigger needs the autopilot's RC channels")
    commands0 = link.user_commands() if link is not None else 0
    seen_off, on_since = False, math.nan
    try:
        while not stop.is_set() and not fired.is_set():
            if trigger.path is not None and trigger.path.exists():
                return True
            if trigger.kind is StartKind.GCS and link is not None and link.user_commands() > commands0:
                return True
            if trigger.kind is StartKind.RC and autopilot is not None:
                now = clock()
                on = trigger.rc_on(autopilot.telemetry(), now)
                seen_off = seen_off or on is False
                on_since = (on_since if math.isfinite(on_since) else now) if on and seen_off else math.nan
                if math.isfinite(on_since) and now - on_since >= RC_HOLD_S:
                    return True
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(fired.wait(), poll_s)
        return fired.is_set() and not stop.is_set()
    finally:
        if signals is not None:
            signals.accept_start = False


async def unless_stopped(stop: asyncio.Event, aw: Awaitable[Any]) -> tuple[bool, Any]:
    """(True, its result) when `aw` finishes first (its exception propagates), (False, None) when `stop` is
    set first: `aw` is then cancelled and awaited."""
    task = asyncio.ensure_future(aw)
    stopper = asyncio.ensure_future(stop.wait())
    try:
        done, _ = await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopper.cancel()
    if task in done:
        return True, task.result()
    task.cancel()
    with contextlib.suppress(BaseException):
        await task
    return False, None
