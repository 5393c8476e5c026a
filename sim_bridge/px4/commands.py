"""PX4's command and parameter rules, as the fake PX4 applies them to a `SimVehicle`.

Commands are read as PX4 reads them: NaN in a parameter that has a default means "use the default"
(NAV_TAKEOFF altitude → MIS_TAKEOFF_ALT), a required parameter that is not finite or out of range is denied,
an unknown command is unsupported. PARAM_SET with a non-finite or out-of-range value is refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.px4 import codec as codec
from sim_bridge.world.vehicle import OBL_ACTION_HOLD, SimVehicle, mode_from_px4

# PX4 identity/calibration params (INT32) that ground stations read to judge calibration (QGC, MAVSDK ≤ 2);
# the fake's own, beside the vehicle's.
FIXED_INT_PARAMS: dict[str, int] = {
    "CAL_ACC0_ID": 1310988,
    "CAL_GYRO0_ID": 1310988,
    "CAL_MAG0_ID": 197388,
    "SYS_HITL": 0,
}
VEHICLE_INT_PARAMS: dict[str, int] = {"COM_OBL_RC_ACT": OBL_ACTION_HOLD}

# Accepted ranges of the vehicle's REAL32 params over PARAM_SET (PX4's parameter metadata, rounded; PX4 itself
# leaves the range check to the ground station, the fake refuses out-of-range values). Others: finite only.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "COM_OF_LOSS_T": (0.0, 60.0),
    "COM_FAIL_ACT_T": (0.0, 25.0),
    "MIS_TAKEOFF_ALT": (0.0, 80.0),
    "MPC_TKO_SPEED": (1.0, 5.0),
    "MPC_LAND_SPEED": (0.6, 5.0),
    "RTL_RETURN_ALT": (0.0, 150.0),
    "MPC_XY_CRUISE": (3.0, 20.0),
}
MAX_MSG_ID = (1 << 24) - 1  # MAVLink 2 message ids are 24 bits


def _whole(value: float, lo: int, hi: int) -> int | None:
    """A command parameter that must be a whole number in [lo, hi]: the int, or None (not finite, fractional,
    out of range)."""
    if not math.isfinite(value) or value != math.floor(value) or not lo <= value <= hi:
        return None
    return int(value)


def dispatch(v: SimVehicle, command: int, p: tuple[float, ...], build: Callable[[int], Any | None],
         set_interval: Callable[[int, float], int]) -> tuple[int, str, Any | None]:
    """Apply one COMMAND_LONG/COMMAND_INT to the vehicle: (MAV_RESULT, the reason it was denied, a message to
    send after the ACK or None). `build` makes a message by id (REQUEST_MESSAGE), `set_interval` sets a
    stream's rate (SET_MESSAGE_INTERVAL) and returns its MAV_RESULT."""
    accepted, denied = mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED
    unsupported = mavlink2.MAV_RESULT_UNSUPPORTED
    if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
        # PX4 rounds param1 and accepts 0 (disarm) or 1 (arm) only; param2 21196 forces (NaN: not forced).
        action = round(p[0]) if math.isfinite(p[0]) else None
        if action not in (0, 1):
            return denied, f"arm/disarm param1 {p[0]:g}: expected 0 or 1", None
        force = math.isfinite(p[1]) and round(p[1]) == codec.FORCE_ARM_MAGIC
        res = v.arm() if action == 1 else v.disarm(force=force)
    elif command == mavlink2.MAV_CMD_DO_SET_MODE:
        base, main = _whole(p[0], 0, 255), _whole(p[1], 0, 255)
        sub = 0 if math.isnan(p[2]) else _whole(p[2], 0, 255)  # NaN sub mode: none (main modes without one)
        if base is None or main is None or sub is None:
            return denied, f"mode {p[0]:g}/{p[1]:g}/{p[2]:g}: expected whole numbers 0..255", None
        if not base & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return denied, "only PX4 custom modes are supported", None
        mode = mode_from_px4(main, sub)
        if mode is None:
            return denied, f"mode {main}/{sub} not simulated", None
        res = v.set_mode(mode)
    elif command == mavlink2.MAV_CMD_NAV_TAKEOFF:
        # param7 is the AMSL altitude; NaN (MAVSDK's default) means MIS_TAKEOFF_ALT. At or below home,
        # PX4 climbs to MIS_TAKEOFF_ALT too; above its range, or ±inf, the command is denied.
        rel_m = None
        if not math.isnan(p[6]):
            top_m = PARAM_RANGES["MIS_TAKEOFF_ALT"][1]
            if not math.isfinite(p[6]) or p[6] - v.home_alt_m > top_m:
                return denied, f"takeoff altitude {p[6]:g} m: expected NaN or ≤ {top_m:g} m above home", None
            rel_m = p[6] - v.home_alt_m
        res = v.takeoff(rel_m)
    elif command == mavlink2.MAV_CMD_NAV_LAND:
        res = v.land()
    elif command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        res = v.rtl()
    elif command in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
        msg_id = _whole(p[0], 0, MAX_MSG_ID) if command == mavlink2.MAV_CMD_REQUEST_MESSAGE else \
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        if msg_id is None:
            return denied, f"message id {p[0]:g}: expected a whole number 0..{MAX_MSG_ID}", None
        msg = build(msg_id)
        if msg is None:
            return unsupported, "", None  # e.g. COMPONENT_METADATA: MAVSDK then stops asking
        return accepted, "", msg
    elif command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
        msg_id = _whole(p[0], 0, MAX_MSG_ID)
        if msg_id is None or not math.isfinite(p[1]):
            return denied, f"message interval {p[0]:g}/{p[1]:g} us: expected a message id and a finite " \
                           "interval", None
        return set_interval(msg_id, p[1]), "", None
    else:
        return unsupported, "", None
    return (accepted, "", None) if res.accepted else (denied, res.reason, None)


class ParamTable:
    """The parameters the fake serves: the vehicle's (REAL32) and the fake's own INT32 ones."""

    def __init__(self, vehicle: SimVehicle) -> None:
        self.vehicle = vehicle
        self._ints = {**FIXED_INT_PARAMS, **VEHICLE_INT_PARAMS}

    def names(self) -> list[str]:
        return sorted(set(self.vehicle.param_names()) | set(self._ints))

    def get(self, name: str) -> tuple[float, int]:
        """(value, MAV_PARAM_TYPE)."""
        if name in self._ints:
            return float(self._ints[name]), mavlink2.MAV_PARAM_TYPE_INT32
        return self.vehicle.get_param(name), mavlink2.MAV_PARAM_TYPE_REAL32

    def set_local(self, name: str, value: float) -> None:
        """Set from outside the link (a test, `uds sitl --param`); ValueError for an unknown name or a refused
        value."""
        if name in self._ints:
            if value != math.floor(value):
                raise ValueError(f"{name} is an integer parameter, got {value!r}")
            self._ints[name] = int(value)
        elif name not in self.vehicle.param_names() or not self.vehicle.set_param(name, float(value)):
            raise ValueError(f"{name}: unknown parameter or refused value {value!r}")

    def set_from_link(self, name: str, raw: float) -> str | None:
        """PARAM_SET of a known name with its value as it travelled: None when applied, else why it was
        refused (the old value stays)."""
        _, ptype = self.get(name)  # the stored type decides the decoding, as PX4
        value = codec.decode_param(raw, ptype)
        if name in self._ints:
            self._ints[name] = int(value)  # INT32 travels bytewise: every bit pattern is an int
            return None
        lo, hi = PARAM_RANGES.get(name, (-math.inf, math.inf))
        if math.isfinite(value) and lo <= value <= hi and self.vehicle.set_param(name, value):
            return None
        bounds = f" in {lo:g}..{hi:g}" if name in PARAM_RANGES else ""
        return f"{name}: {value:g} refused (finite{bounds})"
