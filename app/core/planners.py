"""The motion-planning strategies (paper §III-A) as pure functions: state + gate → trajectory.

Every strategy flies two segments: from the current commanded state to the
gate centre, then on along the gate normal to an exit point behind it. The
15 Hz replanning starts each plan from the previous plan's commanded
(p, v, a) at "now", so the setpoint stream is continuous in what each
polynomial can match:

| strategy        | polynomial          | start matches | at the gate      | end            |
|-----------------|---------------------|---------------|------------------|----------------|
| `min-vel`       | linear (Eq. 3)      | p             | p                | p              |
| `min-acc`       | cubic (Eq. 4)       | p, v          | p, v_pass        | p, v_pass      |
| `min-jerk`      | quintic (Eq. 5)     | p, v, a       | p, v_pass, a = 0 | p, v_pass, 0   |
| `min-jerk-stop` | quintic             | p, v, a       | p, v_pass, a = 0 | p, v = a = 0   |
| `safe`          | quintic braking     | p, v, a       | —                | stop, then hold|
| `ruckig`        | time-optimal, jerk-limited (beyond the paper), same targets as `min-jerk` |

Time allocation: one table, `TIME_ALLOCATION`: nominal speed through the gate and the acceleration
that times each segment (trapezoidal, from the current speed: `segment_time`); the pass speed is capped at
what that acceleration reaches on the way (`pass_speed`). The strategies are made Pareto-different, so
each is the cheapest somewhere and a switcher has something to learn:

| strategy        | speed | accel | fastest when                                    |
|-----------------|-------|-------|-------------------------------------------------|
| `min-acc`       | 4.5   | 1.5   | already fast, gate far: top speed, slow to build |
| `min-jerk`      | 3.5   | 4.0   | slow start, medium range                        |
| `min-jerk-stop` | 3.0   | 8.0   | from (near) rest, short range; stops after gate |
| `min-vel`       | 2.5   | 12.0  | a short hop from a hover (velocity step)        |

(speed m/s, accel m/s².) The pass-speed cap matters: without it every polynomial ends at its nominal speed
however short the segment, and the strategy with the highest speed is the fastest from every state.
`min-vel`'s velocity steps are tracked worst by the PX4-like controller: it is the least safe strategy
in this simulator, where the paper has it the safest. The race figures are in the README.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from app.core import polynomials as poly
from app.core.frames import FloatArray


class Strategy(str, Enum):
    MIN_VEL = "min-vel"
    MIN_ACC = "min-acc"
    MIN_JERK = "min-jerk"
    MIN_JERK_STOP = "min-jerk-stop"
    SAFE = "safe"
    RUCKIG = "ruckig"


# Every name `planner.name` accepts, in the order benchmarks list them: the learned switcher and its two
# smoothed variants, the fixed strategies, the switcher file's σ²-threshold rule, and the ruckig baseline.
SELECTORS: tuple[str, ...] = ("uds", "uds-dwell", "uds-hyst", Strategy.MIN_VEL.value, Strategy.MIN_ACC.value,
                              Strategy.MIN_JERK.value, Strategy.MIN_JERK_STOP.value, "threshold",
                              Strategy.RUCKIG.value)

# The switcher's five classes, in the paper's order.
SWITCHER_CLASSES: tuple[Strategy, ...] = (Strategy.MIN_VEL, Strategy.MIN_ACC, Strategy.MIN_JERK,
                                          Strategy.MIN_JERK_STOP, Strategy.SAFE)


@dataclass(frozen=True)
class Allocation:
    """Nominal speed through the gate and the acceleration used to allocate segment times."""

    speed_m_s: float
    accel_m_s2: float
    exit_m: float  # exit point behind the gate along its normal


TIME_ALLOCATION: dict[Strategy, Allocation] = {
    Strategy.MIN_VEL: Allocation(speed_m_s=2.5, accel_m_s2=12.0, exit_m=1.0),
    Strategy.MIN_ACC: Allocation(speed_m_s=4.5, accel_m_s2=1.5, exit_m=1.5),
    Strategy.MIN_JERK: Allocation(speed_m_s=3.5, accel_m_s2=4.0, exit_m=1.5),
    Strategy.MIN_JERK_STOP: Allocation(speed_m_s=3.0, accel_m_s2=8.0, exit_m=1.2),
    Strategy.SAFE: Allocation(speed_m_s=0.0, accel_m_s2=2.5, exit_m=0.0),
    Strategy.RUCKIG: Allocation(speed_m_s=2.5, accel_m_s2=5.0, exit_m=1.5),
}

# ruckig limits (per axis: north, east, down): documented here, used only by the ruckig strategy.
# Chosen near min-acc's nominal speed: the PX4-like controller tracks ≤ 3 m/s turns cleanly.
RUCKIG_MAX_VEL_M_S = (3.0, 3.0, 1.5)
RUCKIG_MAX_ACC_M_S2 = (4.0, 4.0, 2.5)
RUCKIG_MAX_JERK_M_S3 = (20.0, 20.0, 12.0)

MIN_SEGMENT_S = 0.2


@dataclass(frozen=True)
class KinematicState:
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    acc_ned_m_s2: FloatArray

    @staticmethod
    def at_rest(pos_ned_m: FloatArray) -> KinematicState:
        return KinematicState(np.asarray(pos_ned_m, float), np.zeros(3), np.zeros(3))


@dataclass(frozen=True)
class Segment:
    coeffs: FloatArray  # (3, deg + 1), lowest order first
    duration_s: float


@dataclass(frozen=True)
class Trajectory:
    strategy: Strategy
    segments: tuple[Segment, ...]
    yaw_rad: float
    ruckig_traj: object | None = None  # ruckig.Trajectory for the ruckig strategy

    @property
    def duration_s(self) -> float:
        if self.ruckig_traj is not None:
            return float(self.ruckig_traj.duration)  # type: ignore[attr-defined]
        return float(sum(s.duration_s for s in self.segments))

    def sample(self, t_s: float) -> KinematicState:
        """(p, v, a) at t; after the end the final point is held at rest."""
        if self.ruckig_traj is not None:
            t = min(max(t_s, 0.0), self.duration_s)
            p, v, a = self.ruckig_traj.at_time(t)  # type: ignore[attr-defined]
            if t_s > self.duration_s:
                # It ends in the gate at v_pass: coast on through it (the next tick replans to the next gate).
                v_end = np.array(v)
                return KinematicState(np.array(p) + v_end * (t_s - self.duration_s), v_end, np.zeros(3))
            return KinematicState(np.array(p), np.array(v), np.array(a))
        t = max(t_s, 0.0)
        for seg in self.segments:
            if t <= seg.duration_s:
                p, v, a = poly.sample(seg.coeffs, t)
                return KinematicState(p, v, a)
            t -= seg.duration_s
        last = self.segments[-1]
        return KinematicState.at_rest(poly.evaluate(last.coeffs, last.duration_s))


def segment_time(distance_m: float, speed_m_s: float, accel_m_s2: float, v0_m_s: float = 0.0) -> float:
    """Trapezoidal time to cover d from speed v0 (along the segment) toward the nominal speed at accel a.

    v0 → v_nom takes |v_nom − v0|/a over (v_nom² − v0²)/(2a) metres, the rest cruises at v_nom; a segment too
    short to reach v_nom ends at v_end = √(v0² ± 2ad) and takes 2d/(v0 + v_end). From rest this is
    max(d/v, 2√(d/a))-like; starting at speed it does not brake in the middle of the segment (Zeno replanning).
    """
    d = max(distance_m, 0.0)
    if speed_m_s <= 1e-3:  # (also a gate at the drone: pass_speed → 0)
        return max(MIN_SEGMENT_S, 2.0 * math.sqrt(d / accel_m_s2))
    v0 = min(max(v0_m_s, 0.0), 2.0 * speed_m_s)
    d_ramp = abs(speed_m_s**2 - v0**2) / (2.0 * accel_m_s2)
    if d >= d_ramp:
        t = abs(speed_m_s - v0) / accel_m_s2 + (d - d_ramp) / speed_m_s
    else:
        sign = 1.0 if speed_m_s > v0 else -1.0
        v_end = math.sqrt(max(v0**2 + sign * 2.0 * accel_m_s2 * d, 0.0))
        t = 2.0 * d / max(v0 + v_end, 1e-6)
    return max(MIN_SEGMENT_S, t)


def pass_speed(alloc: Allocation, distance_m: float, v_along_m_s: float) -> float:
    """Speed through the gate: the nominal speed, or what the allocation's acceleration reaches on the way,
    v = √(v0² + 2·a·d), whichever is lower (v0 = current speed toward the gate, ≥ 0).

    Without this bound every polynomial ends at the nominal speed however short the segment, so the
    acceleration in the table is no limit at all and the strategy with the highest speed is fastest
    everywhere (the labels collapse to one class). With it, a high-speed / low-acceleration strategy is fastest
    when already moving and far from the gate, a high-acceleration one from a slow start.
    """
    v0 = max(v_along_m_s, 0.0)
    return min(alloc.speed_m_s, math.sqrt(v0 * v0 + 2.0 * alloc.accel_m_s2 * max(distance_m, 0.0)))


def gate_yaw_target(pos_ned_m: FloatArray, gate_pos_ned_m: FloatArray, gate_yaw_rad: float,
                    align_within_m: float = 1.5) -> float:
    """Face the gate centre; within align_within_m (horizontally) face along the gate normal."""
    d = np.asarray(gate_pos_ned_m) - np.asarray(pos_ned_m)
    horiz = math.hypot(float(d[0]), float(d[1]))
    return gate_yaw_rad if horiz < align_within_m else math.atan2(float(d[1]), float(d[0]))


def plan(strategy: Strategy, start: KinematicState, gate_pos_ned_m: FloatArray, gate_yaw_rad: float,
         table: dict[Strategy, Allocation] = TIME_ALLOCATION) -> Trajectory:
    """The trajectory of one strategy from the commanded state through the gate."""
    alloc = table[strategy]
    p0, v0, a0 = start.pos_ned_m, start.vel_ned_m_s, start.acc_ned_m_s2
    yaw = gate_yaw_target(p0, gate_pos_ned_m, gate_yaw_rad)
    if strategy is Strategy.SAFE:
        return _safe(start, alloc, yaw)
    normal = np.array([math.cos(gate_yaw_rad), math.sin(gate_yaw_rad), 0.0])
    centre = np.asarray(gate_pos_ned_m, dtype=float)
    exit_pt = centre + alloc.exit_m * normal
    to_gate = centre - p0
    dist = float(np.linalg.norm(to_gate))
    v_along = float(v0 @ to_gate) / dist if dist > 1e-9 else 0.0
    speed = pass_speed(alloc, dist, v_along)
    v_pass = speed * normal
    t1 = segment_time(dist, speed, alloc.accel_m_s2, v_along)
    t2 = segment_time(alloc.exit_m, speed, alloc.accel_m_s2, speed)
    zero = np.zeros(3)
    if strategy is Strategy.MIN_VEL:
        segs = (Segment(poly.linear(p0, centre, t1), t1), Segment(poly.linear(centre, exit_pt, t2), t2))
    elif strategy is Strategy.MIN_ACC:
        segs = (Segment(poly.cubic(p0, v0, centre, v_pass, t1), t1),
                Segment(poly.cubic(centre, v_pass, exit_pt, v_pass, t2), t2))
    elif strategy is Strategy.MIN_JERK:
        segs = (Segment(poly.quintic(p0, v0, a0, centre, v_pass, zero, t1), t1),
                Segment(poly.quintic(centre, v_pass, zero, exit_pt, v_pass, zero, t2), t2))
    elif strategy is Strategy.MIN_JERK_STOP:
        # The stop segment needs time to brake from v_pass: 2·exit/speed (mean speed v/2).
        t2 = max(t2, 2.0 * alloc.exit_m / max(speed, 1e-6))
        segs = (Segment(poly.quintic(p0, v0, a0, centre, v_pass, zero, t1), t1),
                Segment(poly.quintic(centre, v_pass, zero, exit_pt, zero, zero, t2), t2))
    elif strategy is Strategy.RUCKIG:
        return _ruckig(start, centre, v_pass, yaw)
    else:  # pragma: no cover - every Strategy is handled above
        raise ValueError(f"unknown strategy {strategy!r}")
    return Trajectory(strategy, segs, yaw)


def _safe(start: KinematicState, alloc: Allocation, yaw: float) -> Trajectory:
    """Brake smoothly to a stop point p + v|v|/(2a), then hold there at zero velocity."""
    v = start.vel_ned_m_s
    speed = float(np.linalg.norm(v))
    stop = start.pos_ned_m + v * speed / (2.0 * alloc.accel_m_s2)
    t = max(MIN_SEGMENT_S, 2.0 * speed / alloc.accel_m_s2)
    zero = np.zeros(3)
    return Trajectory(Strategy.SAFE, (Segment(poly.quintic(start.pos_ned_m, v, start.acc_ned_m_s2, stop, zero, zero,
                                                           t), t),), yaw)


def approach(start: KinematicState, goal_ned_m: FloatArray, speed_m_s: float, accel_m_s2: float,
             yaw_rad: float) -> Trajectory:
    """A slow move to `goal_ned_m`, ending there at rest: one quintic from the commanded (p, v, a), timed by
    `segment_time` at `speed_m_s` (so replanning it every tick does not brake midway). A `safe` trajectory:
    it flies no gate, it only changes the view while searching."""
    goal = np.asarray(goal_ned_m, dtype=float)
    to_goal = goal - start.pos_ned_m
    dist = float(np.linalg.norm(to_goal))
    v_along = float(start.vel_ned_m_s @ to_goal) / dist if dist > 1e-9 else 0.0
    t = segment_time(dist, speed_m_s, accel_m_s2, v_along)
    zero = np.zeros(3)
    seg = Segment(poly.quintic(start.pos_ned_m, start.vel_ned_m_s, start.acc_ned_m_s2, goal, zero, zero, t), t)
    return Trajectory(Strategy.SAFE, (seg,), yaw_rad)


def _ruckig(start: KinematicState, target: FloatArray, v_target: FloatArray, yaw: float) -> Trajectory:
    from ruckig import InputParameter, Result, Ruckig
    from ruckig import Trajectory as RuckigTrajectory

    inp = InputParameter(3)
    inp.current_position = start.pos_ned_m.tolist()
    inp.current_velocity = start.vel_ned_m_s.tolist()
    inp.current_acceleration = start.acc_ned_m_s2.tolist()
    inp.target_position = np.asarray(target, float).tolist()
    inp.target_velocity = np.clip(v_target, -np.array(RUCKIG_MAX_VEL_M_S), np.array(RUCKIG_MAX_VEL_M_S)).tolist()
    inp.target_acceleration = [0.0, 0.0, 0.0]
    inp.max_velocity = list(RUCKIG_MAX_VEL_M_S)
    inp.max_acceleration = list(RUCKIG_MAX_ACC_M_S2)
    inp.max_jerk = list(RUCKIG_MAX_JERK_M_S3)
    traj = RuckigTrajectory(3)
    result = Ruckig(3).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise ValueError(f"ruckig could not plan: {result.name}")
    return Trajectory(Strategy.RUCKIG, (), yaw, ruckig_traj=traj)
