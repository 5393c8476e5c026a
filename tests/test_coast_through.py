"""Coasting through a gate the drone cannot stop short of, rather than braking into it.

When the gate leaves the view the last estimate is flown for `coast_s`; after that the drone brakes and
searches. Braking from where the coast ends can leave it in the gate's frame: too fast to stop short of the
estimate, it flies the estimate on instead. At the last gate only when its last two sightings came within
`coast_s` of each other (a single sighting may be false, and flying through it would end the course on a
phantom).

A scripted perception stands in for DroNet + CovNet (the subject is the pipeline's rule, not the networks): on
the ticks the script names it sees the nearest gate ahead exactly; otherwise it sees nothing. The drone flies
the pipeline's setpoints exactly (a kinematic vehicle), so the test is deterministic.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.core.frames import gate_pose_body, rot_to_quat, rot_z
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, TickReason, VehicleState
from app.core.planners import TIME_ALLOCATION, KinematicState, Strategy
from models.runtime.perception import PerceptionEstimate

GATE_A = np.array([10.0, 0.0, -2.0])
GATE_B = np.array([15.0, 0.0, -2.0])
IMAGE = np.zeros((200, 200, 3), np.uint8)
DT_S = 1.0 / 15.0
START_VEL_M_S = np.array([3.3, 0.0, 0.0])  # flying at gate A: v²/2a = 2.2 m at `safe`'s 2.5 m/s²
COMMIT_M = PipelineConfig().commit_within_m


class SeesOnCue:
    """Sees the nearest gate ahead (within ±45° of the camera) on the ticks in `seen_ticks`, exactly."""

    def __init__(self, gates: list[np.ndarray], seen_ticks: set[int]) -> None:
        self.gates, self.seen_ticks = gates, seen_ticks
        self.tick = 0
        self.pos_ned_m = np.zeros(3)
        self.yaw_rad = 0.0

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        seen = []
        for g in self.gates:
            r, theta, psi, phi = gate_pose_body(self.pos_ned_m, rot_z(self.yaw_rad), g, 0.0)
            if abs(psi) < math.radians(45.0) and r > 0.3 and (g - self.pos_ned_m)[0] > 0.0:
                seen.append((r, theta, psi, phi))
        if self.tick not in self.seen_ticks or not seen:
            return PerceptionEstimate((5.0, math.pi / 2, 0.0, 0.0), 0.02, (0.01, 1e-4, 1e-4, 1e-4), False)
        return PerceptionEstimate(min(seen), 0.95, (0.01, 1e-4, 1e-4, 1e-4), False)


class SeesPlaced(SeesOnCue):
    """On each tick `cues` names, sees a gate standing where the cue puts it (true or not), exactly."""

    def __init__(self, cues: dict[int, np.ndarray]) -> None:
        super().__init__([], set())
        self.cues = cues

    def step(self, image_rgb: object) -> PerceptionEstimate:
        g = self.cues.get(self.tick)
        if g is None:
            return super().step(image_rgb)
        pose = gate_pose_body(self.pos_ned_m, rot_z(self.yaw_rad), g, 0.0)
        return PerceptionEstimate(pose, 0.95, (0.01, 1e-4, 1e-4, 1e-4), False)


def fly(gates: list[np.ndarray], seen_ticks: set[int], start_north_m: float = 5.0, seconds: float = 3.0,
        seer: SeesOnCue | None = None, start_vel_m_s: np.ndarray = START_VEL_M_S,
        strategy: Strategy = Strategy.MIN_JERK,
        ) -> tuple[Pipeline, list[tuple[np.ndarray, np.ndarray, TickReason]]]:
    """From `start_north_m` at `start_vel_m_s`, facing north, flying `strategy`; each tick's (pos, vel, reason)."""
    seer = seer if seer is not None else SeesOnCue(gates, seen_ticks)
    pipe = Pipeline(seer, FixedSelector(strategy), [(g, 0.0) for g in gates])  # type: ignore[arg-type]
    pos, vel, yaw = np.array([start_north_m, 0.0, -2.0]), start_vel_m_s.copy(), 0.0
    ticks: list[tuple[np.ndarray, np.ndarray, TickReason]] = []
    for k in range(int(seconds / DT_S)):
        seer.tick, seer.pos_ned_m, seer.yaw_rad = k, pos, yaw
        out = pipe.tick(k * DT_S, IMAGE, VehicleState(pos, vel, rot_to_quat(rot_z(yaw)), np.zeros(3)))
        ticks.append((pos.copy(), vel.copy(), out.reason))
        sp = out.setpoint((k + 1) * DT_S)
        pos, vel, yaw = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy(), out.trajectory.yaw_rad
    return pipe, ticks


def _coast_ends_at(ticks: list[tuple[np.ndarray, np.ndarray, TickReason]], last_seen_tick: int
                   ) -> tuple[np.ndarray, np.ndarray, TickReason]:
    """The first tick more than `coast_s` after the last sighting, in the pipeline's own arithmetic."""
    coast_s = PipelineConfig().coast_s
    return next(t for k, t in enumerate(ticks) if k * DT_S - last_seen_tick * DT_S > coast_s)


def _cannot_stop_short(pos: np.ndarray, vel: np.ndarray, gate: np.ndarray) -> bool:
    """Flying north at `vel`, a brake at `safe`'s rate would end within `commit_within_m` of `gate`."""
    return bool(vel[0] ** 2 / (2 * TIME_ALLOCATION[Strategy.SAFE].accel_m_s2) >= float(gate[0] - pos[0]) - COMMIT_M)


def test_a_gate_lost_too_close_to_stop_short_of_is_flown_through() -> None:
    pipe, ticks = fly([GATE_A, GATE_B], {0})
    pos, vel, reason = _coast_ends_at(ticks, 0)
    assert float(GATE_A[0] - pos[0]) > COMMIT_M, "the scene did not come about: committed already"
    assert _cannot_stop_short(pos, vel, GATE_A), "the scene did not come about: it could have stopped short"
    assert reason is TickReason.COAST, f"{reason.value} where the coast ran out: it braked toward the gate"
    assert pipe.target == 1, "gate A's pass did not count"
    crossing = next(v for p, v, _ in ticks if p[0] >= GATE_A[0])
    assert crossing[0] > 2.0, f"through gate A at {crossing[0]:.2f} m/s: it braked into it"


def test_a_gate_lost_far_enough_out_to_stop_short_of_is_braked_for() -> None:
    # The same, from 2 m farther out: the coast runs out where a brake stops short of the gate.
    _, ticks = fly([GATE_A, GATE_B], {0}, start_north_m=3.0, seconds=4.0)
    pos, vel, reason = _coast_ends_at(ticks, 0)
    assert not _cannot_stop_short(pos, vel, GATE_A)
    assert reason is TickReason.SEARCH
    assert max(p[0] for p, _, _ in ticks) < GATE_A[0] - COMMIT_M + 0.1


def test_the_last_gate_seen_twice_is_flown_through_and_seen_once_is_braked_for() -> None:
    # The same flight toward the last gate: on two sightings within the coast it flies on through; on one
    # (which may have been a false one), or two further apart, it brakes.
    pipe, ticks = fly([GATE_A], {0, 1})
    assert _coast_ends_at(ticks, 1)[2] is TickReason.COAST
    assert pipe.done, "the course did not end beyond the gate"
    crossing = next(v for p, v, _ in ticks if p[0] >= GATE_A[0])
    assert crossing[0] > 2.0, f"through the last gate at {crossing[0]:.2f} m/s: it braked into it"
    _, ticks = fly([GATE_A], {0})
    assert _coast_ends_at(ticks, 0)[2] is TickReason.SEARCH, "it flew a single sighting of the last gate through"
    # Two sightings 0.67 s apart are not two within the coast: it brakes, too fast as it is to stop short.
    _, ticks = fly([GATE_A], {0, 10}, start_north_m=2.0, seconds=4.0)
    pos, vel, reason = _coast_ends_at(ticks, 10)
    assert _cannot_stop_short(pos, vel, GATE_A), "the scene did not come about: it could stop short"
    assert reason is TickReason.SEARCH, "it flew the last gate through on sightings 0.67 s apart"


def test_a_last_gate_found_still_ahead_on_one_sighting_is_braked_for() -> None:
    # The last gate's estimate was short (three sightings placed it at 7.2 m; it stands at 11.15 m): the drone
    # crosses the estimate's plane and, confirming, sees the gate still ahead, once. The estimate is reset
    # there; the sightings before belong to the short one, so this one is a single sighting of the last gate
    # (it may be false) and, when the coast runs out too fast to stop short, the drone brakes.
    short, true = np.array([7.2, 0.0, -2.0]), np.array([11.15, 0.0, -2.0])
    placed = {0: short, 7: short, 8: short, 16: true}
    pipe, ticks = fly([true], set(), start_north_m=4.0, seconds=3.0, seer=SeesPlaced(placed),
                      start_vel_m_s=np.array([2.5, 0.0, 0.0]))
    assert pipe.reverts == 1, "the scene did not come about: the gate still ahead was not taken up"
    # the short estimate's last sighting (tick 8, 8 ticks before: within the coast) was taken up
    assert ticks[8][2] is TickReason.TRACK, "the scene did not come about: the sighting at tick 8 did not count"
    pos, vel, reason = _coast_ends_at(ticks, 16)
    assert _cannot_stop_short(pos, vel, true), "the scene did not come about: it could stop short"
    assert reason is TickReason.SEARCH, "it flew through on one sighting and the short estimate's"
    # Seen twice once found ahead, it flies on through, as at any last gate seen twice (at ruckig's 3 m/s,
    # so the coast runs out before the commit radius).
    pipe, ticks = fly([true], set(), start_north_m=4.0, seconds=4.0, seer=SeesPlaced({0: short, 17: true, 18: true}),
                      start_vel_m_s=np.array([2.5, 0.0, 0.0]), strategy=Strategy.RUCKIG)
    assert pipe.reverts == 1, "the scene did not come about: the gate still ahead was not taken up"
    pos, vel, reason = _coast_ends_at(ticks, 18)
    assert float(true[0] - pos[0]) > COMMIT_M, "the scene did not come about: committed already"
    assert _cannot_stop_short(pos, vel, true), "the scene did not come about: it could stop short"
    assert reason is TickReason.COAST, f"{reason.value} where the coast ran out, on two sightings since the reset"
    assert pipe.done


@given(st.floats(3.0, 8.0), st.floats(-3.0, 3.0), st.floats(-1.0, 1.0))
def test_a_brake_moving_away_from_the_gate_never_counts_as_unable_to_stop_short(
        speed_m_s: float, v_east_m_s: float, v_down_m_s: float) -> None:
    # 3 m short of gate A: flying at it this fast, a brake at `safe`'s rate ends in it; flying away from it as
    # fast (with any sideways part), v²/2a is as large but a brake cannot end in it.
    pipe = Pipeline(SeesOnCue([GATE_A], set()), FixedSelector(Strategy.MIN_JERK),  # type: ignore[arg-type]
                    [(GATE_A, 0.0)])
    pos = GATE_A - np.array([3.0, 0.0, 0.0])  # v²/2a ≥ 1.8 m against 3 − `commit_within_m` = 1.5 m
    assert pipe._cannot_stop_short(KinematicState(pos, np.array([speed_m_s, 0.0, 0.0]), np.zeros(3)))
    away = np.array([-speed_m_s, v_east_m_s, v_down_m_s])
    assert not pipe._cannot_stop_short(KinematicState(pos, away, np.zeros(3)))
