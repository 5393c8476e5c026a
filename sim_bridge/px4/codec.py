"""Pure MAVLink ⇄ simulator translations for the fake PX4: no sockets, no clocks, no state.

What MAVSDK 4.1 reads from each message (measured against mavsdk 4.1.0, and MAVSDK's
telemetry_impl.cpp):

- HEARTBEAT (compid 1): armed = base_mode & SAFETY_ARMED; flight mode from
  custom_mode = main << 16 | sub << 24 (PX4 px4_custom_mode.h).
- SYS_STATUS: health.is_{gyrometer,accelerometer,magnetometer}_calibration_ok =
  present & health bit of that sensor; is_global_position_ok = GPS present &
  healthy; is_local_position_ok = that, or optical flow / vision; is_armable =
  health & MAV_SYS_STATUS_PREARM_CHECK. LOCAL_POSITION_NED alone sets
  local-position-ok, but the next SYS_STATUS overwrites it, so the GPS bits
  must be set.
- HOME_POSITION: is_home_position_ok (MAVSDK requests it every 2 s until it arrives).
- EXTENDED_SYS_STATE: landed_state and in_air; ATTITUDE_QUATERNION and ATTITUDE
  both set the body rates.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from app.core.frames import FloatArray, ned_to_geodetic, quat_to_rot, rot_to_euler
from app.core.modes import FlightMode, LandedState
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.vehicle import PX4_MODES

SYSTEM_ID = 1
COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
FORCE_ARM_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: force arm / disarm in air

# PX4 v1.14.0 release: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL (255).
PX4_FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE  # as PX4: INT32 params travel bit-for-bit
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
)

SENSOR_BITS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
)

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED (POSITION_TARGET_TYPEMASK).
_POS_IGNORE = (1, 2, 4)
_VEL_IGNORE = (8, 16, 32)
_ACC_IGNORE = (64, 128, 256)
_FORCE_SET = 512
_YAW_IGNORE = 1024
_YAW_RATE_IGNORE = 2048

_LANDED_TO_MAV = {
    LandedState.ON_GROUND: mavlink2.MAV_LANDED_STATE_ON_GROUND,
    LandedState.IN_AIR: mavlink2.MAV_LANDED_STATE_IN_AIR,
    LandedState.TAKING_OFF: mavlink2.MAV_LANDED_STATE_TAKEOFF,
    LandedState.LANDING: mavlink2.MAV_LANDED_STATE_LANDING,
}


# ---------------------------------------------------------------------------- setpoints


# Bounds on a setpoint's set fields; beyond them the whole setpoint is invalid. PX4's controller clamps
# velocity and tilt but flies any finite target; the fake refuses targets no flight can mean.
SETPOINT_LIMITS = {"position": 10_000.0, "velocity": 100.0, "acceleration": 100.0, "yaw_rate": 100.0}
_POS_NAMES, _VEL_NAMES, _ACC_NAMES = ("x", "y", "z"), ("vx", "vy", "vz"), ("afx", "afy", "afz")


def setpoint_problem(
    type_mask: int,
    pos_ned_m: tuple[float, float, float],
    vel_ned_m_s: tuple[float, float, float],
    acc_ned_m_s2: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
) -> str | None:
    """Why a SET_POSITION_TARGET_LOCAL_NED must be ignored as a whole, or None when it may be flown.

    Only fields whose ignore bit is clear count. NaN there is allowed: it means "not controlled" on
    that component, as in PX4's trajectory setpoint. ±inf, or a finite value beyond SETPOINT_LIMITS
    (10 km, 100 m/s, 100 m/s², 100 rad/s), makes the setpoint invalid and it is dropped: it neither
    moves the vehicle nor keeps the offboard stream alive.
    """
    groups = [(pos_ned_m, _POS_IGNORE, _POS_NAMES, SETPOINT_LIMITS["position"], "m"),
              (vel_ned_m_s, _VEL_IGNORE, _VEL_NAMES, SETPOINT_LIMITS["velocity"], "m/s")]
    if not type_mask & _FORCE_SET:
        groups.append((acc_ned_m_s2, _ACC_IGNORE, _ACC_NAMES, SETPOINT_LIMITS["acceleration"], "m/s²"))
    groups.append(((yaw_rate_rad_s,), (_YAW_RATE_IGNORE,), ("yaw_rate",), SETPOINT_LIMITS["yaw_rate"], "rad/s"))
    for values, bits, names, limit, unit in groups:
        for value, bit, name in zip(values, bits, names, strict=True):
            if type_mask & bit or math.isnan(value):
                continue
            if not math.isfinite(value) or abs(value) > limit:
                return f"{name} = {value:g} (set fields must be NaN or finite within ±{limit:g} {unit})"
    if not type_mask & _YAW_IGNORE and math.isinf(yaw_rad):
        return f"yaw = {yaw_rad:g} (must be NaN or finite)"
    return None


def setpoint_from_target(
    type_mask: int,
    frame: int,
    pos_ned_m: tuple[float, float, float],
    vel_ned_m_s: tuple[float, float, float],
    acc_ned_m_s2: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
) -> Setpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED → Setpoint, or None when it carries nothing the fake flies.

    Only MAV_FRAME_LOCAL_NED (1) is accepted, and only valid setpoints (see `setpoint_problem`).
    A component is unset when its ignore bit is set or its value is NaN (PX4 treats NaN as "not
    controlled"). Unset position components become NaN (the vehicle fills them from its state: no
    position control on that axis); unset velocity or acceleration components of a partly set vector
    become 0 feed-forward. With FORCE_SET, afx/afy/afz are forces, which PX4 does not fly: they are ignored.
    """
    if frame != mavlink2.MAV_FRAME_LOCAL_NED:
        return None
    if setpoint_problem(type_mask, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw_rad, yaw_rate_rad_s) is not None:
        return None

    def vector(values: tuple[float, float, float], bits: tuple[int, int, int],
               fill: float) -> FloatArray | None:
        used = [not (type_mask & b) and math.isfinite(v) for v, b in zip(values, bits, strict=True)]
        if not any(used):
            return None
        return np.array([float(v) if u else fill for v, u in zip(values, used, strict=True)])

    pos = vector(pos_ned_m, _POS_IGNORE, math.nan)
    vel = vector(vel_ned_m_s, _VEL_IGNORE, 0.0)
    acc = None if type_mask & _FORCE_SET else vector(acc_ned_m_s2, _ACC_IGNORE, 0.0)
    if pos is None and vel is None and acc is None:
        return None
    yaw = float(yaw_rad) if not type_mask & _YAW_IGNORE and math.isfinite(yaw_rad) else None
    rate_set = not type_mask & _YAW_RATE_IGNORE and math.isfinite(yaw_rate_rad_s)
    rate = float(yaw_rate_rad_s) if rate_set else None
    return Setpoint(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc, yaw_rad=yaw, yaw_rate_rad_s=rate)


# ---------------------------------------------------------------------------- params


def encode_param(value: float, param_type: int) -> float:
    """The float that goes into PARAM_VALUE.param_value (bytewise encoding, as PX4)."""
    if param_type == mavlink2.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_param(raw: float, param_type: int) -> float:
    """Inverse of encode_param for PARAM_SET.param_value."""
    if param_type == mavlink2.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def param_id_text(param_id: bytes | str) -> str:
    text = param_id.decode("ascii", "replace") if isinstance(param_id, bytes) else str(param_id)
    return text.split("\x00", 1)[0]


# ---------------------------------------------------------------------------- modes


def custom_mode_of(mode: FlightMode) -> int:
    """PX4 custom_mode: main mode in byte 2, sub mode in byte 3."""
    main, sub = PX4_MODES[mode]
    return (main << 16) | (sub << 24)


def base_mode_of(mode: FlightMode, armed: bool) -> int:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode is FlightMode.MANUAL:
        base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    else:  # as PX4's get_mavlink_mode_state for AUTO_* and OFFBOARD
        base |= (mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
                 | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return base


def landed_state_to_mav(state: LandedState) -> int:
    return _LANDED_TO_MAV[state]


# ---------------------------------------------------------------------------- telemetry


@dataclass(frozen=True)
class StateSample:
    """What the state messages report: the vehicle truth at t_s (or a stale copy under a freeze fault)."""

    t_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    quat_wxyz: FloatArray
    omega_body_rad_s: FloatArray


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned_m: FloatArray


def time_boot_ms(t_s: float) -> int:
    return max(0, int(round(t_s * 1000.0))) & 0xFFFFFFFF


def local_position_ned(mav: mavlink2.MAVLink, s: StateSample, t_s: float) -> mavlink2.MAVLink_message:
    p, v = s.pos_ned_m, s.vel_ned_m_s
    return mav.local_position_ned_encode(time_boot_ms(t_s), p[0], p[1], p[2], v[0], v[1], v[2])


def attitude_quaternion(mav: mavlink2.MAVLink, s: StateSample, t_s: float) -> mavlink2.MAVLink_message:
    q, w = s.quat_wxyz, s.omega_body_rad_s
    return mav.attitude_quaternion_encode(time_boot_ms(t_s), q[0], q[1], q[2], q[3], w[0], w[1], w[2])


def attitude(mav: mavlink2.MAVLink, s: StateSample, t_s: float) -> mavlink2.MAVLink_message:
    roll, pitch, yaw = rot_to_euler(quat_to_rot(s.quat_wxyz))
    w = s.omega_body_rad_s
    return mav.attitude_encode(time_boot_ms(t_s), roll, pitch, yaw, w[0], w[1], w[2])


def _geodetic(s: StateSample, home: Home) -> tuple[int, int, int]:
    lat, lon, alt = ned_to_geodetic(s.pos_ned_m - home.pos_ned_m, home.lat_deg, home.lon_deg, home.alt_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0))


def global_position_int(mav: mavlink2.MAVLink, s: StateSample, home: Home,
                        t_s: float) -> mavlink2.MAVLink_message:
    lat, lon, alt_mm = _geodetic(s, home)
    rel_mm = int(round((home.pos_ned_m[2] - s.pos_ned_m[2]) * 1000.0))
    v = s.vel_ned_m_s
    yaw = rot_to_euler(quat_to_rot(s.quat_wxyz))[2]
    hdg_cdeg = int(round(math.degrees(yaw) * 100.0)) % 36000
    return mav.global_position_int_encode(time_boot_ms(t_s), lat, lon, alt_mm, rel_mm,
                                          *(int(round(c * 100.0)) for c in v), hdg_cdeg)


def gps_raw_int(mav: mavlink2.MAVLink, s: StateSample, home: Home, t_s: float) -> mavlink2.MAVLink_message:
    lat, lon, alt_mm = _geodetic(s, home)
    v = s.vel_ned_m_s
    ground_cm_s = int(round(math.hypot(v[0], v[1]) * 100.0))
    cog_cdeg = int(round(math.degrees(math.atan2(v[1], v[0])) * 100.0)) % 36000 if ground_cm_s > 0 else 0
    return mav.gps_raw_int_encode(int(t_s * 1e6), mavlink2.GPS_FIX_TYPE_3D_FIX, lat, lon, alt_mm,
                                  80, 120, ground_cm_s, cog_cdeg, 14,
                                  alt_ellipsoid=alt_mm, h_acc=500, v_acc=800, vel_acc=200)


def altitude(mav: mavlink2.MAVLink, s: StateSample, home: Home, t_s: float) -> mavlink2.MAVLink_message:
    local_m = -float(s.pos_ned_m[2])
    rel_m = float(home.pos_ned_m[2] - s.pos_ned_m[2])
    return mav.altitude_encode(int(t_s * 1e6), local_m, home.alt_m + rel_m, local_m, rel_m, math.nan, local_m)


def home_position(mav: mavlink2.MAVLink, home: Home, t_s: float) -> mavlink2.MAVLink_message:
    p = home.pos_ned_m
    return mav.home_position_encode(int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)),
                                    int(round(home.alt_m * 1000.0)), p[0], p[1], p[2],
                                    [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec=int(t_s * 1e6))


def sys_status(mav: mavlink2.MAVLink, voltage_v: float, current_a: float, remaining: float,
               armable: bool) -> mavlink2.MAVLink_message:
    health = SENSOR_BITS | (mavlink2.MAV_SYS_STATUS_PREARM_CHECK if armable else 0)
    present = SENSOR_BITS | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    return mav.sys_status_encode(present, present, health, 150, int(round(voltage_v * 1000.0)),
                                 int(round(current_a * 100.0)), int(round(remaining * 100.0)),
                                 0, 0, 0, 0, 0, 0)


def battery_status(mav: mavlink2.MAVLink, voltage_v: float, current_a: float, used_ah: float,
                   remaining: float) -> mavlink2.MAVLink_message:
    # The pack total in cell 0, as PX4 sends it without per-cell readings.
    voltages = [int(round(voltage_v * 1000.0))] + [0xFFFF] * 9
    return mav.battery_status_encode(0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO,
                                     0x7FFF, voltages, int(round(current_a * 100.0)),
                                     int(round(used_ah * 1000.0)), -1, int(round(remaining * 100.0)))


def autopilot_version(mav: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    return mav.autopilot_version_encode(CAPABILITIES, PX4_FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                        [0] * 8, 0, 0, 0x55445300_00000001)


def position_target_local_ned(mav: mavlink2.MAVLink, sp: Setpoint, t_s: float) -> mavlink2.MAVLink_message:
    """PX4 echoes the setpoint it is flying; unset parts carry their ignore bits."""
    mask = 0
    out: list[float] = []
    parts = ((sp.pos_ned_m, _POS_IGNORE), (sp.vel_ned_m_s, _VEL_IGNORE), (sp.acc_ned_m_s2, _ACC_IGNORE))
    for vec, bits in parts:
        if vec is None:
            mask |= bits[0] | bits[1] | bits[2]
            out += [math.nan] * 3
        else:
            out += [float(c) for c in vec]
    if sp.yaw_rad is None:
        mask |= _YAW_IGNORE
    if sp.yaw_rate_rad_s is None:
        mask |= _YAW_RATE_IGNORE
    yaw = math.nan if sp.yaw_rad is None else sp.yaw_rad
    rate = math.nan if sp.yaw_rate_rad_s is None else sp.yaw_rate_rad_s
    return mav.position_target_local_ned_encode(time_boot_ms(t_s), mavlink2.MAV_FRAME_LOCAL_NED, mask,
                                                *out, yaw, rate)


def statustext(mav: mavlink2.MAVLink, severity: int, text: str) -> mavlink2.MAVLink_message:
    return mav.statustext_encode(severity, text.encode("ascii", "replace")[:50])
