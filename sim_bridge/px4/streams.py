"""Vehicle → MAVLink stream messages for the fake PX4: which streams exist, their rates, their content."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4 import codec as codec
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.dynamics import GRAVITY_M_S2
from sim_bridge.world.vehicle import FlightMode, SimVehicle

_CURRENT_EXPONENT = 1.5  # the thrust → current law of dynamics.step
_IDLE_CURRENT_A = 0.3  # avionics only, disarmed


@dataclass(frozen=True)
class TelemetryRates:
    """Stream rates in Hz (0 disables). SET_MESSAGE_INTERVAL changes them at run time, as on PX4.

    MAVSDK 4.1 asks for EXTENDED_SYS_STATE at 1 Hz on connect, so its landed_state
    and in_air update at 1 Hz; the others stay as set here.
    """

    heartbeat_hz: float = 10.0
    local_position_ned_hz: float = 50.0
    attitude_quaternion_hz: float = 50.0
    attitude_hz: float = 50.0
    position_target_local_ned_hz: float = 50.0  # only while in OFFBOARD, as PX4
    global_position_int_hz: float = 10.0
    gps_raw_int_hz: float = 5.0
    altitude_hz: float = 10.0
    extended_sys_state_hz: float = 10.0
    sys_status_hz: float = 2.0
    battery_status_hz: float = 2.0
    home_position_hz: float = 1.0
    rc_channels_hz: float = 10.0  # the RC receiver (the fake's `rc_us`)


DEFAULT_RATES = TelemetryRates()

STREAM_IDS: dict[str, int] = {
    "heartbeat_hz": mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    "local_position_ned_hz": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "attitude_quaternion_hz": mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "attitude_hz": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "position_target_local_ned_hz": mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "global_position_int_hz": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "gps_raw_int_hz": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    "altitude_hz": mavlink2.MAVLINK_MSG_ID_ALTITUDE,
    "extended_sys_state_hz": mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "sys_status_hz": mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    "battery_status_hz": mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS,
    "home_position_hz": mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
    "rc_channels_hz": mavlink2.MAVLINK_MSG_ID_RC_CHANNELS,
}
# State messages: what a telemetry-freeze fault freezes or silences.
STATE_IDS = frozenset({
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_ALTITUDE, mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
})


def live_sample(v: SimVehicle) -> codec.StateSample:
    s = v.state
    return codec.StateSample(v.t_s, s.pos_ned_m.copy(), s.vel_ned_m_s.copy(), s.quat_wxyz.copy(),
                             s.omega_body_rad_s.copy())


def home_of(v: SimVehicle) -> codec.Home:
    return codec.Home(v.home_lat_deg, v.home_lon_deg, v.home_alt_m, np.asarray(v.home_ned_m, dtype=float))


def current_a(v: SimVehicle) -> float:
    """Battery current: hover_current · (thrust / hover thrust)^1.5 when armed."""
    if not v.armed:
        return _IDLE_CURRENT_A
    hover_n = v.params.mass_kg * GRAVITY_M_S2
    return v.params.hover_current_a * (max(v.state.thrust_n, 0.0) / hover_n) ** _CURRENT_EXPONENT


def vehicle_message(mav: mavlink2.MAVLink, msg_id: int, v: SimVehicle, sample: codec.StateSample | None,
                    echo: Setpoint | None, stamp_s: float | None = None) -> Any | None:
    """One stream message about `v`, or None when there is nothing to say (e.g. no setpoint to echo).

    `sample` is the state the STATE_IDS messages report (the truth, or a frozen
    copy under a fault); they carry the vehicle's own time, so a client can match
    them to the simulator exactly (`stamp_s` instead, when a fault freezes the timestamps too).
    """
    t_s = v.t_s
    if msg_id in STATE_IDS:
        t_s = v.t_s if stamp_s is None else stamp_s
        assert sample is not None
        home = home_of(v)
        if msg_id == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return codec.local_position_ned(mav, sample, t_s)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return codec.attitude_quaternion(mav, sample, t_s)
        if msg_id == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            return codec.attitude(mav, sample, t_s)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return codec.global_position_int(mav, sample, home, t_s)
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT:
            return codec.gps_raw_int(mav, sample, home, t_s)
        return codec.altitude(mav, sample, home, t_s)
    if msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
        status = (mavlink2.MAV_STATE_EMERGENCY if v.crashed else
                  mavlink2.MAV_STATE_ACTIVE if v.armed else mavlink2.MAV_STATE_STANDBY)
        return mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                    codec.base_mode_of(v.mode, v.armed), codec.custom_mode_of(v.mode), status)
    if msg_id == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        landed = codec.landed_state_to_mav(v.landed_state)
        return mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_MC, landed)
    if msg_id == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
        return codec.sys_status(mav, v.battery_voltage_v, current_a(v), v.battery_remaining,
                                armable=not v.crashed)
    if msg_id == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
        return codec.battery_status(mav, v.battery_voltage_v, current_a(v), v.state.battery_used_ah,
                                    v.battery_remaining)
    if msg_id == mavlink2.MAVLINK_MSG_ID_HOME_POSITION:
        return codec.home_position(mav, home_of(v), t_s)
    if msg_id == mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
        if v.mode is not FlightMode.OFFBOARD or echo is None:
            return None
        return codec.position_target_local_ned(mav, echo, t_s)
    if msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return codec.autopilot_version(mav)
    return None
