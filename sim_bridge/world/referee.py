"""Gate rules: collisions with frame bars, passes through the opening, misses, ground and geofence.

The drone is a sphere of DRONE_RADIUS_M (props included). A gate counts as
passed when the drone's centre crosses the gate plane in the direction of
passage (gate +x) through the opening, in course order. Crossing the plane of
the next gate forwards outside the opening, within MISS_RADIUS_M of its centre,
is a miss; crossings farther away are ignored (the drone is elsewhere on the
course). Backward crossings are ignored. Touching any frame bar of any gate is
a gate_collision, and is checked every physics step, so it takes precedence
over a pass in the same step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from app.core.frames import FloatArray
from app.core.modes import NamedEnum
from sim_bridge.world.tracks import GATE_BAR_M, GATE_OPENING_M, Gate

DRONE_RADIUS_M = 0.3
MISS_RADIUS_M = 4.0

_H_OPEN = GATE_OPENING_M / 2
_H_OUT = _H_OPEN + GATE_BAR_M
_H_BAR = GATE_BAR_M / 2


class Outcome(NamedEnum):
    SUCCESS = "success"
    GATE_COLLISION = "gate_collision"
    MISSED_GATE = "missed_gate"
    GROUND = "ground"
    GEOFENCE = "geofence"
    TIMEOUT = "timeout"
    FAILSAFE = "failsafe"


class Crossing(str, Enum):
    NONE = "none"
    PASS = "pass"
    MISS = "miss"


# Bars as (centre, half extents) in the gate frame (x passage, y right, z down).
BAR_BOXES_G: tuple[tuple[FloatArray, FloatArray], ...] = (
    (np.array([0.0, 0.0, -(_H_OPEN + _H_BAR)]), np.array([_H_BAR, _H_OUT, _H_BAR])),  # top
    (np.array([0.0, 0.0, _H_OPEN + _H_BAR]), np.array([_H_BAR, _H_OUT, _H_BAR])),  # bottom
    (np.array([0.0, -(_H_OPEN + _H_BAR), 0.0]), np.array([_H_BAR, _H_BAR, _H_OPEN])),  # left
    (np.array([0.0, _H_OPEN + _H_BAR, 0.0]), np.array([_H_BAR, _H_BAR, _H_OPEN])),  # right
)


def to_gate_frame(pos_ned_m: FloatArray, gate: Gate) -> FloatArray:
    return np.array(_to_gate_frame(pos_ned_m, gate))


def _to_gate_frame(pos_ned_m: FloatArray, gate: Gate) -> tuple[float, float, float]:
    c, s = math.cos(gate.yaw_rad), math.sin(gate.yaw_rad)
    g = gate.position_ned_m
    dn, de, dd = float(pos_ned_m[0]) - g[0], float(pos_ned_m[1]) - g[1], float(pos_ned_m[2]) - g[2]
    # p_g = R_z(yaw)ᵀ (p − c)
    return (c * dn + s * de, -s * dn + c * de, dd)


def sphere_box_distance(p: FloatArray, centre: FloatArray, half: FloatArray) -> float:
    """Distance from a point to an axis-aligned box (0 inside)."""
    q = np.abs(np.asarray(p) - centre) - half
    return float(np.linalg.norm(np.maximum(q, 0.0)))


def hits_gate(pos_ned_m: FloatArray, gate: Gate, radius_m: float = DRONE_RADIUS_M) -> bool:
    x, y, z = _to_gate_frame(pos_ned_m, gate)
    if abs(x) > radius_m + _H_BAR or abs(y) > radius_m + _H_OUT or abs(z) > radius_m + _H_OUT:
        return False
    p = np.array([x, y, z])
    return any(sphere_box_distance(p, c, h) < radius_m for c, h in BAR_BOXES_G)


def classify_crossing(prev_pos_ned_m: FloatArray, pos_ned_m: FloatArray, gate: Gate) -> Crossing:
    """Did the segment prev→pos cross the gate plane forwards, and where?"""
    ax = _to_gate_frame(prev_pos_ned_m, gate)[0]
    bx = _to_gate_frame(pos_ned_m, gate)[0]
    if not (ax < 0.0 <= bx):
        return Crossing.NONE
    a = to_gate_frame(prev_pos_ned_m, gate)
    b = to_gate_frame(pos_ned_m, gate)
    frac = -a[0] / (b[0] - a[0])
    hit = a + frac * (b - a)
    if abs(hit[1]) < _H_OPEN and abs(hit[2]) < _H_OPEN:
        return Crossing.PASS
    if math.hypot(hit[1], hit[2]) <= MISS_RADIUS_M:
        return Crossing.MISS
    return Crossing.NONE


@dataclass(frozen=True)
class RefereeEvent:
    kind: str  # "gate_passed" or an Outcome value
    gate_index: int | None
    t_s: float


class Referee:
    """Tracks course progress and decides the one result of a flight."""

    def __init__(self, gates: tuple[Gate, ...], geofence_contains, time_limit_s: float = 120.0) -> None:
        self.gates = gates
        self._in_fence = geofence_contains
        self.time_limit_s = time_limit_s
        self.next_gate = 0
        self.gate_times_s: list[float] = []
        self.outcome: Outcome | None = None
        self.outcome_t_s: float | None = None
        # Per gate: centre and the squared horizontal radius beyond which no bar can be touched. A rotation
        # keeps x² + y², and |x| ≤ a, |y| ≤ b imply x² + y² ≤ a² + b²: the reject is exact (with a margin for
        # rounding), and saves the frame transform for the gates far away — nearly all of them, every step.
        reach2 = ((DRONE_RADIUS_M + _H_BAR) ** 2 + (DRONE_RADIUS_M + _H_OUT) ** 2) * (1.0 + 1e-9) + 1e-9
        self._near = [(g, float(g.position_ned_m[0]), float(g.position_ned_m[1]), float(g.position_ned_m[2]),
                       reach2) for g in gates]

    @property
    def finished(self) -> bool:
        return self.outcome is not None

    @property
    def lap_time_s(self) -> float | None:
        """First gate to last gate, for successful flights only."""
        if self.outcome is not Outcome.SUCCESS or len(self.gate_times_s) < 1:
            return None
        return self.gate_times_s[-1] - self.gate_times_s[0]

    def _end(self, outcome: Outcome, t_s: float) -> RefereeEvent:
        self.outcome = outcome
        self.outcome_t_s = t_s
        return RefereeEvent(outcome.value, self.next_gate if self.next_gate < len(self.gates) else None, t_s)

    def fail(self, outcome: Outcome, t_s: float) -> RefereeEvent | None:
        return None if self.finished else self._end(outcome, t_s)

    def update(self, prev_pos_ned_m: FloatArray, pos_ned_m: FloatArray, t_s: float,
               race_time_s: float) -> list[RefereeEvent]:
        if self.finished:
            return []
        pn, pe, pd = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        z_reach = DRONE_RADIUS_M + _H_OUT
        for gate, gn, ge, gd, reach2 in self._near:
            dn, de = pn - gn, pe - ge
            if abs(pd - gd) > z_reach or dn * dn + de * de > reach2:
                continue  # as hits_gate's first test, without the transform
            if hits_gate(pos_ned_m, gate):
                return [self._end(Outcome.GATE_COLLISION, t_s)]
        if not self._in_fence(pos_ned_m):
            return [self._end(Outcome.GEOFENCE, t_s)]
        events: list[RefereeEvent] = []
        crossing = classify_crossing(prev_pos_ned_m, pos_ned_m, self.gates[self.next_gate])
        if crossing is Crossing.PASS:
            self.gate_times_s.append(t_s)
            events.append(RefereeEvent("gate_passed", self.next_gate, t_s))
            self.next_gate += 1
            if self.next_gate == len(self.gates):
                events.append(self._end(Outcome.SUCCESS, t_s))
                return events
        elif crossing is Crossing.MISS:
            events.append(self._end(Outcome.MISSED_GATE, t_s))
            return events
        if race_time_s > self.time_limit_s:
            events.append(self._end(Outcome.TIMEOUT, t_s))
        return events
