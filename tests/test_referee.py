"""Gate rules as properties: straight lines through, around and into a gate."""

import math

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from sim_bridge.world.referee import (
    DRONE_RADIUS_M,
    MISS_RADIUS_M,
    Crossing,
    Outcome,
    Referee,
    classify_crossing,
    hits_gate,
)
from sim_bridge.world.tracks import GATE_BAR_M, GATE_OPENING_M, Gate, paper_track

H_OPEN = GATE_OPENING_M / 2
H_OUT = H_OPEN + GATE_BAR_M
yaws = st.floats(-math.pi, math.pi, allow_nan=False)


def gate_to_ned(gate: Gate, p_g: np.ndarray) -> np.ndarray:
    return gate.pos + gate.rot_g2n @ p_g


def fly_line(gate: Gate, y: float, z: float, steps: int = 200) -> tuple[list[Crossing], bool]:
    """A straight line along the gate normal at lateral offset (y, z), from 3 m before to 3 m after."""
    xs = np.linspace(-3.0, 3.0, steps)
    pts = [gate_to_ned(gate, np.array([x, y, z])) for x in xs]
    crossings = [classify_crossing(a, b, gate) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    hit = any(hits_gate(p, gate) for p in pts)
    return [c for c in crossings if c is not Crossing.NONE], hit


@given(yaws, st.floats(-(H_OPEN - DRONE_RADIUS_M) + 1e-3, H_OPEN - DRONE_RADIUS_M - 1e-3),
       st.floats(-(H_OPEN - DRONE_RADIUS_M) + 1e-3, H_OPEN - DRONE_RADIUS_M - 1e-3))
def test_clear_pass_through_opening(yaw: float, y: float, z: float) -> None:
    gate = Gate((3.0, -2.0, -2.0), yaw)
    crossings, hit = fly_line(gate, y, z)
    assert crossings == [Crossing.PASS] and not hit


@given(yaws, st.floats(H_OUT + DRONE_RADIUS_M + 1e-3, MISS_RADIUS_M - 0.1), st.floats(0, 2 * math.pi))
def test_outside_the_frame_is_a_miss_without_collision(yaw: float, radius: float, angle: float) -> None:
    y, z = radius * math.cos(angle), radius * math.sin(angle)
    assume(max(abs(y), abs(z)) > H_OUT + DRONE_RADIUS_M)
    gate = Gate((0.0, 0.0, -3.0), yaw)
    crossings, hit = fly_line(gate, y, z)
    assert crossings == [Crossing.MISS] and not hit


@given(yaws, st.sampled_from(["left", "right", "top", "bottom"]),
       st.floats(-(H_OPEN + DRONE_RADIUS_M * 0.9), H_OPEN + DRONE_RADIUS_M * 0.9), st.floats(-0.25, 0.25))
def test_line_through_a_bar_collides(yaw: float, side: str, along: float, depth: float) -> None:
    centre = H_OPEN + GATE_BAR_M / 2 + depth  # within 0.3 m of the bar's middle: the sphere touches it
    y, z = {"left": (-centre, along * 0.0), "right": (centre, 0.0), "top": (along, -centre),
            "bottom": (along, centre)}[side]
    gate = Gate((1.0, 1.0, -2.5), yaw)
    _, hit = fly_line(gate, y, z)
    assert hit


def test_far_crossing_is_ignored_and_backwards_is_ignored() -> None:
    gate = Gate((0.0, 0.0, -2.0), 0.0)
    assert fly_line(gate, MISS_RADIUS_M + 1.0, 0.0)[0] == []
    a, b = gate_to_ned(gate, np.array([0.5, 0, 0])), gate_to_ned(gate, np.array([-0.5, 0, 0]))
    assert classify_crossing(a, b, gate) is Crossing.NONE


def test_referee_order_and_result() -> None:
    track = paper_track()
    ref = Referee(track.gates, track.geofence.contains, time_limit_s=100.0)
    t = 0.0
    # Skip gate 0: crossing gate 1's opening first is not a pass of gate 0 (gate 0 is still next).
    g1 = track.gates[1]
    ev = ref.update(gate_to_ned(g1, np.array([-0.1, 0, 0])), gate_to_ned(g1, np.array([0.1, 0, 0])), t, t)
    assert ev == [] and ref.next_gate == 0
    for i, g in enumerate(track.gates):
        t += 1.0
        ev = ref.update(gate_to_ned(g, np.array([-0.05, 0, 0])), gate_to_ned(g, np.array([0.05, 0, 0])), t, t)
        assert ev[0].kind == "gate_passed" and ev[0].gate_index == i
    assert ref.outcome is Outcome.SUCCESS
    assert ref.lap_time_s == float(len(track.gates) - 1)


def test_referee_geofence_and_timeout() -> None:
    track = paper_track()
    ref = Referee(track.gates, track.geofence.contains, time_limit_s=5.0)
    p = np.array([0.0, 0.0, -1.0])
    assert ref.update(p, p, 1.0, 1.0) == []
    assert ref.update(p, p, 6.0, 6.0)[0].kind == "timeout"
    ref2 = Referee(track.gates, track.geofence.contains)
    far = np.array([0.0, 0.0, -40.0])
    assert ref2.update(p, far, 1.0, 1.0)[0].kind == "geofence"


@given(yaws, st.floats(-4.0, 4.0), st.floats(-4.0, 4.0), st.floats(-4.0, 4.0))
def test_collision_prefilter_agrees_with_the_full_test(yaw: float, n: float, e: float, d: float) -> None:
    """The referee skips gates too far to touch before transforming into their frame: it must call a
    collision exactly when hits_gate does, including points on the edge of the reach."""
    gate = Gate(np.array([1.0, -2.0, -1.5]), yaw)
    pos = gate.pos + np.array([n, e, d])
    ref = Referee((gate,), lambda p: True)
    events = ref.update(pos, pos, 0.0, 0.0)
    assert (bool(events) and events[0].kind == Outcome.GATE_COLLISION.value) == hits_gate(pos, gate)
