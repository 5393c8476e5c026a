"""The autopilot edge: one async Protocol the flight app flies through, whatever is behind it.

Implementations: `MavsdkAutopilot` (a Pixhawk or the fake PX4 over MAVLink) and
the simulator's lock-step link. Units and frames: NED metres,
origin at home; body FRD; radians (degrees appear only inside the MAVSDK
implementation, where MAVSDK's API asks for them).

Errors: every refused or failed call raises `AutopilotError` (never a
transport-specific exception), with `reason` a stable upper-case word
(e.g. COMMAND_DENIED, TIMEOUT, NO_SYSTEM, NOT_CONNECTED, NO_AUTOPILOT).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from app.core.modes import FlightMode, LandedState

FloatArray = NDArray[np.float64]



class AutopilotError(RuntimeError):
    """A command the autopilot refused or that could not be delivered."""

    def __init__(self, reason: str, origin: str, detail: str = "") -> None:
        super().__init__(f"{origin}: {reason}{' (' + detail + ')' if detail else ''}")
        self.reason = reason
        self.origin = origin
        self.detail = detail


def _frozen_vec(values: object, n: int) -> FloatArray:
    arr = np.array(values, dtype=float).reshape(n)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class NedSetpoint:
    """An offboard target in local NED: position with optional velocity / acceleration feed-forward.

    The flight app's planner output, at the edge. `acc_ned_m_s2=None` sends no acceleration.
    """

    pos_ned_m: FloatArray
    yaw_rad: float
    vel_ned_m_s: FloatArray = field(default_factory=lambda: _frozen_vec((0.0, 0.0, 0.0), 3))
    acc_ned_m_s2: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _frozen_vec(self.pos_ned_m, 3))
        object.__setattr__(self, "vel_ned_m_s", _frozen_vec(self.vel_ned_m_s, 3))
        if self.acc_ned_m_s2 is not None:
            object.__setattr__(self, "acc_ned_m_s2", _frozen_vec(self.acc_ned_m_s2, 3))
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))


@dataclass(frozen=True)
class VehicleTelemetry:
    """The newest vehicle state as the autopilot reports it.

    t_s: local monotonic time (time.monotonic()) at which the newest position
    sample arrived, NaN before the first one. Arrays are read-only; NaN until
    their first message. quat_wxyz rotates body (FRD) vectors into NED.

    Freshness, from the autopilot's own clock (NaN where the link cannot tell):
    autopilot_t_s is the autopilot's timestamp of the newest position sample
    (seconds since its boot); clock_offset_s maps it onto the local monotonic
    clock (local = autopilot + offset), measured with MAVLink TIMESYNC, so
    `now - (autopilot_t_s + clock_offset_s)` is how old the sample is, link
    latency included; link_rtt_s is the fastest of the recent TIMESYNC round trips.
    """

    t_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    quat_wxyz: FloatArray
    omega_body_rad_s: FloatArray
    armed: bool
    flight_mode: FlightMode
    landed_state: LandedState
    in_air: bool
    connected: bool = True  # False once heartbeats stop (MAVSDK: after ~3 s)
    battery_pct: float = float("nan")  # remaining charge, 0–100; NaN when unknown
    autopilot_t_s: float = float("nan")
    clock_offset_s: float = float("nan")
    link_rtt_s: float = float("nan")
    rc_us: tuple[int, ...] = ()  # the RC receiver's channels in µs (RC_CHANNELS; 0: no value), channel 1 first
    rc_t_s: float = float("nan")  # local monotonic time the newest RC_CHANNELS arrived

    def sample_age_s(self, now_s: float) -> float:
        """How old the newest position sample is on the local clock (NaN when the link cannot tell)."""
        return now_s - (self.autopilot_t_s + self.clock_offset_s)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_ned_m", _frozen_vec(self.pos_ned_m, 3))
        object.__setattr__(self, "vel_ned_m_s", _frozen_vec(self.vel_ned_m_s, 3))
        object.__setattr__(self, "quat_wxyz", _frozen_vec(self.quat_wxyz, 4))
        object.__setattr__(self, "omega_body_rad_s", _frozen_vec(self.omega_body_rad_s, 3))


@dataclass(frozen=True)
class Health:
    local_position_ok: bool
    global_position_ok: bool
    home_position_ok: bool
    armable: bool


@runtime_checkable
class GroundLink(Protocol):
    """The ground station's side of the link (QGroundControl, through the autopilot or mavlink-router)."""

    def user_commands(self) -> int:
        """How many MAV_CMD_USER_1 commands for this program have arrived (each is acknowledged)."""

    def send_statustext(self, severity: int, text: str, chunk_id: int = 0, chunk_seq: int = 0) -> None:
        """One STATUSTEXT (MAV_SEVERITY, at most 50 characters; `chunk_id` non-zero for a message in chunks);
        non-blocking, never raises."""


@runtime_checkable
class Autopilot(Protocol):
    """What the flight app needs from an autopilot. All methods are coroutines except telemetry()."""

    async def connect(self, url: str, timeout_s: float = 10.0) -> None:
        """Open the link and wait for an autopilot; AutopilotError(NO_AUTOPILOT) after timeout_s."""

    async def wait_healthy(self, timeout_s: float = 10.0) -> Health:
        """Wait until local position, home position and arming checks are ok; AutopilotError(TIMEOUT)."""

    async def get_param(self, name: str) -> float | None:
        """The autopilot parameter `name` (REAL32 or INT32, as a float), None if the autopilot has no such
        parameter; AutopilotError(TIMEOUT) if it does not answer."""

    async def arm(self) -> None: ...

    async def disarm(self) -> None: ...

    async def takeoff(self, alt_m: float) -> None:
        """Climb to alt_m above home in the autopilot's takeoff mode (then it holds)."""

    async def start_offboard(self, initial: NedSetpoint) -> None:
        """Stream `initial`, wait until the autopilot can accept offboard (> 1 s of stream), switch to it."""

    async def stop_offboard(self) -> None:
        """Leave offboard (the autopilot holds position) and stop streaming setpoints."""

    def set_position_velocity_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                  yaw_rad: float) -> None:
        """Send one position + velocity feed-forward setpoint now (non-blocking, never queued)."""

    def set_position_velocity_acceleration_ned(self, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray,
                                               acc_ned_m_s2: FloatArray, yaw_rad: float) -> None:
        """As set_position_velocity_ned with an acceleration feed-forward too."""

    async def hold(self) -> None: ...

    def request_hold(self) -> None:
        """Ask for HOLD now without waiting for the answer; safe to call from any thread, even while the
        event loop is stalled (the watchdog's way out)."""

    async def land(self) -> None:
        """Land where the vehicle is; PX4 disarms on touchdown."""

    def telemetry(self) -> VehicleTelemetry:
        """The cached newest state (cheap, non-blocking)."""

    async def close(self) -> None:
        """Stop background work and release the link; idempotent."""
