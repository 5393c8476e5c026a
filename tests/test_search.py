"""Searching for a gate not yet seen: the yaw sweeps about the bearing to the estimate, then the drone creeps
toward it, stopping short; a gate DroNet misses from the start position is found either way.

A scripted perception stands in for DroNet + CovNet (the subject is the pipeline's search, not the networks):
it reports the true pose of the gate, visible only where the script says. The drone tracks the pipeline's
setpoints exactly (a kinematic vehicle, yaw included), so the test is deterministic.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from app.core.frames import gate_pose_body, rot_to_quat, rot_z, wrap_pi
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, TickReason, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import PerceptionEstimate
from sim_bridge.world.tracks import GATE_BAR_M, GATE_OPENING_M

GATE = np.array([12.0, 1.0, -2.0])
PRIOR = GATE + np.array([0.4, -0.3, 0.1])
IMAGE = np.zeros((200, 200, 3), np.uint8)
DT_S = 1.0 / 15.0

# (position, yaw) → does this perception see the gate from there?
Seen = Callable[[np.ndarray, float], bool]


class ScriptedPerception:
    def __init__(self, seen: Seen) -> None:
        self.seen = seen
        self.pos_ned_m = np.zeros(3)
        self.yaw_rad = 0.0

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        r, theta, psi, phi = gate_pose_body(self.pos_ned_m, rot_z(self.yaw_rad), GATE, 0.0)
        p_gate = 0.95 if self.seen(self.pos_ned_m, self.yaw_rad) else 0.3  # a miss: the gate is there
        return PerceptionEstimate((r, theta, psi, phi), p_gate, (0.01, 1e-4, 1e-4, 1e-4), False)


def bearing_off_rad(pos_ned_m: np.ndarray, yaw_rad: float, target_ned_m: np.ndarray = GATE) -> float:
    d = target_ned_m - pos_ned_m
    return float(wrap_pi(yaw_rad - math.atan2(float(d[1]), float(d[0]))))


def fly(seen: Seen, seconds: float = 40.0, start_ned_m: tuple[float, float, float] = (0.0, 0.0, -2.0)
        ) -> tuple[Pipeline, list[tuple[float, np.ndarray, float, TickReason]]]:
    """Fly the one-gate course from `start_ned_m` (at rest, facing north); returns the pipeline and each tick's
    (t, pos, yaw, reason)."""
    perception = ScriptedPerception(seen)
    pipe = Pipeline(perception, FixedSelector(Strategy.MIN_JERK), [(PRIOR, 0.0)])  # type: ignore[arg-type]
    pos, vel, yaw = np.array(start_ned_m, float), np.zeros(3), 0.0
    ticks: list[tuple[float, np.ndarray, float, TickReason]] = []
    for k in range(int(seconds / DT_S)):
        t = k * DT_S
        perception.pos_ned_m, perception.yaw_rad = pos, yaw
        out = pipe.tick(t, IMAGE, VehicleState(pos, vel, rot_to_quat(rot_z(yaw)), np.zeros(3)))
        ticks.append((t, pos.copy(), yaw, out.reason))
        if pipe.done:
            break
        sp = out.setpoint(t + DT_S)
        pos, vel, yaw = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy(), out.trajectory.yaw_rad
    return pipe, ticks


def test_a_gate_missed_head_on_is_found_by_the_sweep() -> None:
    # This perception misses the gate while the camera points within 8° of it: hovering and facing it, the
    # drone would never see it.
    pipe, ticks = fly(lambda pos, yaw: abs(bearing_off_rad(pos, yaw)) > math.radians(8.0))
    assert pipe.done, "the gate was never found"
    first = next(i for i, tk in enumerate(ticks) if tk[3] is not TickReason.SEARCH)
    assert ticks[first][0] < PipelineConfig().search_period_s, "found only after the sweep gave way to the creep"


def test_the_sweep_holds_position_and_stays_within_its_swing() -> None:
    cfg = PipelineConfig()
    _, ticks = fly(lambda pos, yaw: False, seconds=cfg.search_period_s - 0.5)
    assert all(tk[3] is TickReason.SEARCH for tk in ticks)
    travelled = max(float(np.linalg.norm(tk[1][:2])) for tk in ticks)
    assert travelled < 0.05, f"drifted {travelled:.3f} m while sweeping in place"
    offs = [abs(bearing_off_rad(tk[1], tk[2], PRIOR)) for tk in ticks]  # about the estimate: the prior
    assert max(offs) <= math.radians(cfg.search_sweep_deg) + 1e-6
    assert max(offs) >= 0.9 * math.radians(cfg.search_sweep_deg), "the yaw did not swing"


def test_a_gate_seen_only_from_near_is_found_by_creeping_toward_it() -> None:
    # Seen only from within 7 m: the start is 12 m away, so only the creep finds it.
    pipe, ticks = fly(lambda pos, yaw: float(np.linalg.norm(GATE - pos)) < 7.0)
    assert pipe.done, f"never found; got to {min(float(np.linalg.norm(GATE - tk[1])) for tk in ticks):.2f} m"


def test_the_creep_stops_short_of_a_gate_never_seen() -> None:
    cfg = PipelineConfig()
    pipe, ticks = fly(lambda pos, yaw: False, seconds=60.0)
    assert not pipe.done and all(tk[3] is TickReason.SEARCH for tk in ticks)
    horiz = [math.hypot(*(PRIOR - tk[1])[:2]) for tk in ticks]
    assert min(horiz) >= cfg.creep_stop_m - 0.05, f"closed to {min(horiz):.2f} m of a gate it never saw"
    assert horiz[-1] <= cfg.creep_stop_m + 0.2, f"stopped {horiz[-1]:.2f} m away: the creep did not go on"
    speeds = [float(np.linalg.norm(b[1] - a[1])) / DT_S for a, b in zip(ticks, ticks[1:], strict=False)]
    assert max(speeds) < 2.0 * cfg.creep_speed_m_s, f"crept at up to {max(speeds):.2f} m/s"


def test_a_drone_at_rest_too_near_an_unseen_gate_backs_off_and_flies_through() -> None:
    # At rest 1 m in front of the gate, which it sees plainly: sightings that close do not count as a first, so
    # the drone searches, then backs away until they count, and flies through.
    pipe, ticks = fly(lambda pos, yaw: True, start_ned_m=(GATE[0] - 1.0, GATE[1], GATE[2]))
    norths = [float(pos[0]) for _, pos, _, _ in ticks]
    assert pipe.done, f"never flew through; stayed between {min(norths):.1f} and {max(norths):.1f} m north"
    assert min(norths) < GATE[0] - PipelineConfig().first_range_min_m  # it backed away to where a sighting counts
    assert norths[-1] > GATE[0]


def test_a_drone_that_comes_to_rest_near_the_gate_backs_off_before_a_whole_swing() -> None:
    # Blind throughout (P(gate) 0.3), at rest 1 m from the gate: it backs away at once, not after a swing.
    cfg = PipelineConfig()
    _, ticks = fly(lambda pos, yaw: False, seconds=cfg.search_period_s - 1.0,
                   start_ned_m=(PRIOR[0] - 1.0, PRIOR[1], PRIOR[2]))
    horiz = [math.hypot(*(PRIOR - tk[1])[:2]) for tk in ticks]
    assert horiz[-1] > cfg.first_range_min_m, f"still {horiz[-1]:.2f} m from the gate after {ticks[-1][0]:.1f} s"


def test_a_drone_still_moving_near_the_gate_brakes_before_it_backs_off() -> None:
    # Blind, passing 1 m in front of the gate sideways at 3 m/s: the search brakes to a hover first (backing
    # off from there would only re-aim a drone still moving); the back-off waits until it has come to rest.
    cfg = PipelineConfig()
    perception = ScriptedPerception(lambda pos, yaw: False)
    pipe = Pipeline(perception, FixedSelector(Strategy.MIN_JERK), [(PRIOR, 0.0)])  # type: ignore[arg-type]
    pos = PRIOR - np.array([1.0, 0.0, 0.0])
    perception.pos_ned_m = pos
    out = pipe.tick(0.0, IMAGE, VehicleState(pos, np.array([0.0, 3.0, 0.0]), rot_to_quat(rot_z(0.0)), np.zeros(3)))
    assert out.reason is TickReason.SEARCH
    end = out.setpoint(30.0).pos_ned_m
    assert math.hypot(*(PRIOR - end)[:2]) < cfg.first_range_min_m, "backed off while still moving"


def test_a_drone_at_rest_beside_the_opening_backs_off_along_the_gate_axis() -> None:
    # Blind, at rest in the gate's plane 0.5 m off its centre (0.3 m from the side bar): it backs away
    # straight out of the opening, along the gate's axis, not sideways along the line from the estimate
    # through the drone, which would run it past the side bar.
    cfg = PipelineConfig()
    _, ticks = fly(lambda pos, yaw: False, seconds=cfg.search_period_s - 1.0,
                   start_ned_m=(PRIOR[0] - 0.05, PRIOR[1] + 0.5, PRIOR[2]))
    near_plane = [tk[1] for tk in ticks if abs(float(tk[1][0] - PRIOR[0])) <= GATE_BAR_M / 2 + 0.2]
    lateral = max(abs(float(p[1] - PRIOR[1])) for p in near_plane)
    assert lateral <= 0.5 + 0.05, f"moved {lateral:.2f} m sideways while still within the gate's depth"
    assert lateral < GATE_OPENING_M / 2
    end = ticks[-1][1]
    assert PRIOR[0] - end[0] > cfg.first_range_min_m, f"backed off only to {PRIOR[0] - end[0]:.2f} m in front"
