"""Checks before anything is armed: a fence that can hold the course, PX4's own failsafe, the link's latency.

Pure functions; each returns the problems it found (empty when all is well), one line each.

Fence. The geofence must contain, with room to spare, everything the flight will do: the climb column
over the start (from just off the ground to the first gate's height), every gate centre with room for
the drone's passage, and the point beyond the last gate where its pass is confirmed. A fence
that does not is refused before connecting (a box that excludes home, a ceiling below the course, a
cylinder smaller than the course); at the field the vehicle's own position is checked too.

PX4's offboard-loss failsafe. Whatever kills this program (SIGKILL, a power glitch, a kernel panic) also
stops its setpoints; from then on only PX4 can save the vehicle, and it does so after `COM_OF_LOSS_T`
seconds with the action `COM_OBL_RC_ACT`. Required:
- `COM_OF_LOSS_T` in (0, `max_loss_s`] (PX4's default is 1 s): at racing speed every second of a
  stale setpoint is metres flown blind;
- `COM_OBL_RC_ACT` one of Position (0), Land (4), Hold (5): the actions that stop the vehicle where it is.
  Return (3) climbs and flies home across the course, Altitude and Manual (1, 2) need a pilot on the
  sticks, Terminate and Disarm (6, 7) drop the vehicle.
Both must exist: an autopilot that does not have them is not flown. (PX4 before 1.14 also has
`COM_OBL_ACT`, the action without RC; it is not read: set it the same way.)

Latency. Half the TIMESYNC round trip must be within `max_one_way_s`: on a slower link every decision is
made on a position that is already that old.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from app.core.frames import FloatArray
from app.core.pipeline import passage_dir
from app.core.safety import FLOOR_ALT_M, Fence

OFFBOARD_LOSS_TIMEOUT = "COM_OF_LOSS_T"
OFFBOARD_LOSS_ACTION = "COM_OBL_RC_ACT"
PX4_PARAMS = (OFFBOARD_LOSS_TIMEOUT, OFFBOARD_LOSS_ACTION)
OBL_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
               7: "Disarm"}
SAFE_OBL_ACTIONS = (0, 4, 5)
GATE_CLEARANCE_M = 0.5  # a gate centre at least this far inside the fence: room for the drone passing it
FLOAT32_TOL = 1e-6  # relative: parameters are REAL32
CLIMB_FLOOR_M = FLOOR_ALT_M + 0.2  # the climb column starts this high above the ground


def _inside(fence: Fence, p: FloatArray, clearance_m: float) -> bool:
    return fence.contains(np.asarray(p, float), margin_m=-clearance_m)


def fence_problems(fence: Fence, start_ned_m: FloatArray, gates: list[tuple[FloatArray, float]],
                   confirm_beyond_m: float) -> list[str]:
    """What of the flight the fence cannot hold (in the order it would be flown)."""
    problems: list[str] = []
    start = np.asarray(start_ned_m, float)
    if not gates:
        return ["the course has no gates"]
    first_d = float(np.asarray(gates[0][0], float)[2])
    bottom = np.array([start[0], start[1], -CLIMB_FLOOR_M])
    top = np.array([start[0], start[1], first_d])
    for name, p in (("the take-off point", bottom), ("the climb to the first gate's height", top)):
        if not _inside(fence, p, 0.0):
            problems.append(f"{name} ({_fmt(p)}) is outside the geofence")
    for i, (pos, _) in enumerate(gates):
        if not _inside(fence, pos, GATE_CLEARANCE_M):
            problems.append(f"gate {i + 1} ({_fmt(pos)}) is not {GATE_CLEARANCE_M:g} m inside the geofence")
    last, yaw = gates[-1]
    beyond = np.asarray(last, float) + confirm_beyond_m * passage_dir(yaw)
    if not _inside(fence, beyond, 0.0):
        problems.append(f"the point {confirm_beyond_m:g} m beyond the last gate ({_fmt(beyond)}), where its "
                        "pass is confirmed, is outside the geofence")
    return problems


def position_problem(fence: Fence, pos_ned_m: FloatArray) -> str | None:
    """The vehicle, before arming, must stand inside the fence (seen from above: it is on the ground)."""
    p = np.asarray(pos_ned_m, float)
    if not np.all(np.isfinite(p)):
        return "the vehicle's position is not known"
    if not _inside(fence, np.array([p[0], p[1], -CLIMB_FLOOR_M]), 0.0):
        return f"the vehicle stands at {_fmt(p)}, outside the geofence"
    return None


def px4_param_problems(values: Mapping[str, float | None], max_loss_s: float) -> list[str]:
    problems: list[str] = []
    loss = values.get(OFFBOARD_LOSS_TIMEOUT)
    if loss is None or not math.isfinite(loss):
        problems.append(f"PX4 has no parameter {OFFBOARD_LOSS_TIMEOUT}")
    elif not 0.0 < loss <= max_loss_s * (1.0 + FLOAT32_TOL):  # REAL32 on the wire: 0.3 reads 0.30000001
        problems.append(f"PX4 {OFFBOARD_LOSS_TIMEOUT} = {loss:g} s; required in (0, {max_loss_s:g}] s, so that "
                        "PX4 fails safe soon after this program stops")
    action = values.get(OFFBOARD_LOSS_ACTION)
    if action is None or not math.isfinite(action):
        problems.append(f"PX4 has no parameter {OFFBOARD_LOSS_ACTION}")
    elif int(action) not in SAFE_OBL_ACTIONS or action != int(action):
        name = OBL_ACTIONS.get(int(action), "unknown") if action == int(action) else "unknown"
        allowed = ", ".join(f"{OBL_ACTIONS[a]} ({a})" for a in SAFE_OBL_ACTIONS)
        problems.append(f"PX4 {OFFBOARD_LOSS_ACTION} = {action:g} ({name}); required one of {allowed}")
    return problems


def latency_problem(rtt_s: float, max_one_way_s: float) -> str | None:
    if not math.isfinite(rtt_s):
        return "the link's latency could not be measured (no TIMESYNC answer from the autopilot)"
    if rtt_s / 2.0 > max_one_way_s:
        return (f"link latency {1e3 * rtt_s / 2.0:.0f} ms one way (TIMESYNC round trip {1e3 * rtt_s:.0f} ms); "
                f"the limit is {1e3 * max_one_way_s:.0f} ms")
    return None


def _fmt(p: FloatArray) -> str:
    n, e, d = (float(v) for v in np.asarray(p, float))
    return f"N {n:.1f} E {e:.1f} alt {-d:.1f} m"
