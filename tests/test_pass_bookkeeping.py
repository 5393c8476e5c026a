"""Which gate the pipeline flies to after a pass: when a sighting takes the pass back, and when it must not.

A scripted perception stands in for DroNet + CovNet (the subject is the pipeline's bookkeeping): it sees the
nearest gate in front of the camera, exactly, and reports its yaw as a symmetric gate looks, folded into
±90° (seen from behind, a gate looks as it does from the front). The drone's states are given tick by tick,
the pipeline's setpoints are not flown.
"""

from __future__ import annotations

import math

import numpy as np

from app.core.frames import gate_pose_body, rot_to_quat, rot_z, wrap_pi
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, TickReason, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import PerceptionEstimate

GATE_A = np.array([10.0, 0.0, -2.0])
GATE_B = np.array([14.0, 0.0, -2.0])  # 4 m on: gates stand at least 3.5 m apart
IMAGE = np.zeros((200, 200, 3), np.uint8)
VAR = (0.01, 1e-4, 1e-4, 1e-4)
DT = 1.0 / 15.0


class SeesGates:
    """Sees the nearest of `gates` (all facing north) that lies in front of the camera within ±45°; a gate
    whose `reported` position is set is seen there instead (a DroNet that misjudges its range)."""

    def __init__(self, gates: list[np.ndarray], blind: bool = False) -> None:
        self.gates, self.blind = gates, blind
        self.unfamiliar = False  # the frames look like nothing DroNet was trained on: its pose is not used
        self.reported: dict[int, np.ndarray] = {}
        self.state: VehicleState | None = None

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        assert self.state is not None
        w, x, y, z = self.state.quat_wxyz
        rot = rot_z(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        seen = []
        for k, g in enumerate(self.gates):
            r, theta, psi, phi = gate_pose_body(self.state.pos_ned_m, rot, self.reported.get(k, g), 0.0)
            if abs(psi) < math.radians(45.0) and r > 0.3:
                folded = float(wrap_pi(phi - math.copysign(math.pi, phi))) if abs(phi) > math.pi / 2 else phi
                seen.append((r, (r, theta, psi, folded)))
        if self.unfamiliar:
            return PerceptionEstimate((5.0, 0.0, 0.0, 0.0), 0.95, VAR, False, unfamiliarity=2.0)
        if self.blind or not seen:
            return PerceptionEstimate((5.0, math.pi / 2, 0.0, 0.0), 0.02, VAR, False)
        return PerceptionEstimate(min(seen)[1], 0.95, VAR, False)


def _state(north_m: float, yaw_rad: float = 0.0) -> VehicleState:
    return VehicleState(np.array([north_m, 0.0, -2.0]), np.zeros(3), rot_to_quat(rot_z(yaw_rad)), np.zeros(3))


def _ticks(pipe: Pipeline, seer: SeesGates, states: list[VehicleState]) -> None:
    for k, state in enumerate(states):
        seer.state = state
        pipe.tick(k * DT, IMAGE, state)


def _two_gates(seer: SeesGates) -> Pipeline:
    return Pipeline(seer, FixedSelector(Strategy.MIN_JERK), [(GATE_A, 0.0), (GATE_B, 0.0)])  # type: ignore[arg-type]


def test_a_pass_counted_short_of_the_gate_is_taken_back_when_the_gate_is_seen_ahead() -> None:
    seer = SeesGates([GATE_A, GATE_B])
    seer.reported[0] = GATE_A - np.array([1.5, 0.0, 0.0])  # read 1.5 m short: its plane is "crossed" at 8.5 m
    pipe = _two_gates(seer)
    _ticks(pipe, seer, [_state(5.0), _state(5.2)])
    seer.reported.clear()  # from here the gate is seen where it is, 1.3 m ahead
    _ticks(pipe, seer, [_state(8.7)])
    assert pipe.reverts == 1 and pipe.target == 0


def test_a_pass_counted_well_short_is_taken_back_by_a_close_sighting_at_the_gates_place_on_the_course() -> None:
    # Read 2.5 m short, so the sighting of the real gate lies beyond `previous_gate_m` of its estimate; it is
    # nearer gate A's place on the course than B's, so it is A, still ahead.
    seer = SeesGates([GATE_A, GATE_B])
    seer.reported[0] = GATE_A - np.array([2.5, 0.0, 0.0])
    pipe = _two_gates(seer)
    _ticks(pipe, seer, [_state(4.0), _state(4.2)])
    seer.reported.clear()
    _ticks(pipe, seer, [_state(7.7), _state(8.5)])
    assert pipe.reverts == 1 and pipe.target == 0


def test_a_close_first_sighting_of_the_next_gate_does_not_take_the_pass_back() -> None:
    # Past gate A, blind (a disturbance) until the drone is 1.5 m from gate B: that sighting is too close to
    # count as B's first, and it is not gate A either, so the target stays B.
    seer = SeesGates([GATE_A, GATE_B])
    pipe = _two_gates(seer)
    _ticks(pipe, seer, [_state(5.0), _state(5.2)])
    seer.blind = True
    _ticks(pipe, seer, [_state(10.3), _state(11.5)])
    assert pipe.target == 1
    seer.blind = False
    _ticks(pipe, seer, [_state(12.5), _state(12.5)])
    assert pipe.target == 1 and pipe.reverts == 0


def test_the_gate_just_passed_seen_from_behind_does_not_take_the_pass_back() -> None:
    # Past gate A the drone has turned round (yaw 180°) 2 m beyond it: A, seen from behind, looks as if it
    # faced the drone, so along its own apparent facing the drone stands in front of it. It has passed it.
    seer = SeesGates([GATE_A])
    pipe = _two_gates(seer)
    _ticks(pipe, seer, [_state(5.0), _state(5.2), _state(10.3)])
    assert pipe.target == 1
    _ticks(pipe, seer, [_state(12.0, math.pi), _state(12.0, math.pi)])
    assert pipe.target == 1 and pipe.reverts == 0


def _at_rest_after_a_white_out(pipe: Pipeline, seer: SeesGates, north_m: float) -> None:
    """Gate A tracked from 5 m, then a white-out: the last estimate is flown for `coast_s` (to 6.3 m), then the
    drone searches, at rest at `north_m`; the white-out ends there."""
    _ticks(pipe, seer, [_state(5.0), _state(5.2)])
    seer.blind = True
    _ticks(pipe, seer, [_state(5.2 + 0.1 * k) for k in range(12)] + [_state(north_m)] * 12)
    assert pipe.target == 0
    seer.blind = False


def test_a_drone_at_rest_in_the_targets_opening_that_sees_the_next_gate_counts_the_pass() -> None:
    # Braked blind through a disturbance, the drone came to rest 0.2 m short of gate A's plane, in its
    # opening: the plane is never crossed, and from there, the disturbance over, it sees gate B ahead.
    seer = SeesGates([GATE_A, GATE_B])
    pipe = _two_gates(seer)
    _at_rest_after_a_white_out(pipe, seer, 9.8)
    _ticks(pipe, seer, [_state(9.8), _state(9.8)])
    assert pipe.target == 1 and pipe.reverts == 0
    assert float(np.linalg.norm(pipe.filter.pos_ned_m - GATE_B)) < 0.1  # B's sighting went to B's estimate


def test_the_next_gate_seen_from_short_of_the_targets_opening_does_not_count_the_pass() -> None:
    # At rest 1.7 m short of gate A (outside the commit distance, so the tick is a search), A not seen from
    # there (DroNet misses it) and gate B in view beyond it: the drone has not reached A.
    seer = SeesGates([GATE_A, GATE_B])
    pipe = _two_gates(seer)
    _at_rest_after_a_white_out(pipe, seer, 8.3)
    seer.reported[0] = GATE_A + np.array([0.0, 30.0, 0.0])  # out of view
    seer.state = _state(8.3)
    out = pipe.tick(100.0, IMAGE, seer.state)
    assert out.reason is not TickReason.COMMIT and pipe.target == 0


def test_the_next_gate_seen_behind_from_the_targets_opening_does_not_count_the_pass() -> None:
    # A hairpin: gate B stands behind gate A's plane, off to the side. At rest in A's opening, short of its
    # plane, the drone turns and sees B: B is behind it along A's facing, so A is not passed.
    gate_b = np.array([8.0, 4.0, -2.0])
    seer = SeesGates([GATE_A, gate_b])
    pipe = Pipeline(seer, FixedSelector(Strategy.MIN_JERK), [(GATE_A, 0.0), (gate_b, math.pi)])  # type: ignore[arg-type]
    _at_rest_after_a_white_out(pipe, seer, 9.8)
    _ticks(pipe, seer, [_state(9.8, math.atan2(4.0, -1.8))])
    assert pipe.target == 0


def test_a_pass_at_a_standstill_starts_the_next_search_afresh() -> None:
    # Gate A's estimate is 1.3 m long. Tracked from 3 m, then lost; the coast over, the scene turns unfamiliar
    # (so the drone brakes rather than coast through), and it comes to rest
    # past the real gate, in the estimate's opening, and starts backing away from the estimate. As it starts,
    # it sees gate B once, 2.3 m ahead (too near to count as B's first sighting), and loses it again. The pass
    # counts; B's search must not go on backing away toward A: it backs off from B, along B's axis, and
    # never goes back through A. (The drone flies the setpoints exactly.)
    gate_b = np.array([13.5, 0.0, -2.0])
    seer = SeesGates([GATE_A, gate_b])
    pipe = Pipeline(seer, FixedSelector(Strategy.MIN_JERK), [(GATE_A, 0.0), (gate_b, 0.0)])  # type: ignore[arg-type]
    seer.reported[0] = GATE_A + np.array([1.3, 0.0, 0.0])
    pos, vel = np.array([3.0, 0.0, -2.0]), np.zeros(3)
    glimpse_k: int | None = None
    norths_after: list[float] = []
    prev_north = pos[0]
    reasons: list[TickReason] = []
    for k in range(200):
        backing_away = k > 30 and pos[0] < prev_north - 1e-3
        if glimpse_k is None and backing_away:
            glimpse_k = k
        seer.blind = k >= 26 and k != glimpse_k  # seen through tick 25, then once more: the glimpse of B
        seer.unfamiliar = 35 <= k < 65  # from where the coast would end, until it has come to rest
        seer.state = VehicleState(pos, vel, rot_to_quat(rot_z(0.0)), np.zeros(3))
        out = pipe.tick(k * DT, IMAGE, seer.state)
        reasons.append(out.reason)
        if glimpse_k is not None:
            norths_after.append(float(pos[0]))
        prev_north = pos[0]
        sp = out.setpoint((k + 1) * DT)
        pos, vel = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy()
    assert glimpse_k is not None and 10.8 < norths_after[0] < GATE_A[0] + 1.3, "the scene did not come about"
    assert reasons[34:36] == [TickReason.COAST, TickReason.UNFAMILIAR], \
        f"the scene did not come about: the coast ends at {reasons[34:36]}, not where the unfamiliar stretch starts"
    assert pipe.target == 1, "the pass at a standstill did not count"
    assert min(norths_after) > GATE_A[0] + 0.3, f"went back to {min(norths_after):.2f} m north, through gate A"
    assert abs(norths_after[-1] - (gate_b[0] - PipelineConfig().back_off_m)) < 0.2, \
        f"ended at {norths_after[-1]:.2f} m north: it did not back off from gate B"
