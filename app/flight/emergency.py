"""The landing that needs nothing but the autopilot: what the flight program does when its setpoint streamer
has failed and the core can no longer command.

HOLD (with a hover target for what MAVSDK re-sends), then LAND, then disarm once on the ground. It ends
when the vehicle is disarmed, the link is lost or a pilot takes over; never while the vehicle is armed and
the program still has the link.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable

import numpy as np

from app.core.mission import Phase, Reason
from app.core.modes import PILOT_MODES, FlightMode, LandedState
from app.flight.flight_core import FlightCore
from firmware_interface.protocol import Autopilot, AutopilotError


async def emergency_landing(ap: Autopilot, core: FlightCore, clock: Callable[[], float], command_timeout_s: float,
                            command_log: Callable[[str, str], None], why: str) -> None:
    """The streamer is gone, so the core cannot command: HOLD, LAND, disarm once on the ground, all
    through the autopilot alone. Ends when the vehicle is disarmed, the link is lost or a pilot takes
    over; never while it is armed and the program still has the link."""
    r = core.mission.rules
    m = core.mission
    tel = ap.telemetry()
    if tel.flight_mode in PILOT_MODES:  # a pilot already flies it: stay out
        m.force(clock(), Phase.ABORTED, Reason.TAKEOVER, f"flight mode {tel.flight_mode}: {why}")
        core.log_events()
        return
    if m.phase in (Phase.CLIMB, Phase.RACE, Phase.FINISH, Phase.HOLD):
        m.force(clock(), Phase.HOLD, Reason.INTERNAL_FAULT, why)
        core.log_events()
        with contextlib.suppress(Exception):  # what MAVSDK re-sends from here: a hover, not a race setpoint
            hover = core.hover_target(tel)
            ap.set_position_velocity_ned(hover, np.zeros(3), core.last_yaw())
        ap.request_hold()  # also stops the re-send: PX4's own failsafe backs a lost HOLD
        with contextlib.suppress(AutopilotError, asyncio.TimeoutError):
            await asyncio.wait_for(ap.hold(), command_timeout_s)
        await asyncio.sleep(r.hold_before_land_s)
    m.force(clock(), Phase.LANDING, Reason.INTERNAL_FAULT, why)
    core.log_events()
    last_land = last_disarm = -math.inf
    ground_since: float | None = None
    while True:
        now, tel = clock(), ap.telemetry()
        if not tel.armed:
            m.force(now, Phase.LANDED, Reason.DISARMED_ON_GROUND)
            break
        if not tel.connected:
            m.force(now, Phase.ABORTED, Reason.LINK_LOST, "autopilot reports the link down")
            break
        if tel.flight_mode in PILOT_MODES:
            m.force(now, Phase.ABORTED, Reason.TAKEOVER, f"flight mode {tel.flight_mode} while landing")
            break
        ground_since = (ground_since if ground_since is not None else now) \
            if tel.landed_state is LandedState.ON_GROUND else None
        try:
            if ground_since is not None and now - ground_since >= r.disarm_after_s and \
                    now - last_disarm > r.retry_s:
                last_disarm = now
                await ap.disarm()
            elif tel.flight_mode is not FlightMode.LAND and ground_since is None and now - last_land > r.retry_s:
                last_land = now
                await ap.land()
        except AutopilotError as exc:
            command_log("emergency", f"failed: {exc}")
        await asyncio.sleep(0.1)
    core.log_events()
