"""Planner invariants: boundary conditions, continuity under replanning, stop at rest."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from app.core.planners import TIME_ALLOCATION, KinematicState, Strategy, approach, pass_speed, plan

pos = arrays(np.float64, 3, elements=st.floats(-10, 10))
vel = arrays(np.float64, 3, elements=st.floats(-3, 3))
acc = arrays(np.float64, 3, elements=st.floats(-4, 4))
yaws = st.floats(-math.pi, math.pi)
gate = arrays(np.float64, 3, elements=st.floats(-15, 15))
POLY = [Strategy.MIN_VEL, Strategy.MIN_ACC, Strategy.MIN_JERK, Strategy.MIN_JERK_STOP, Strategy.SAFE]
# What each strategy's start matches (0: p, 1: p and v, 2: p, v and a).
ORDER = {Strategy.MIN_VEL: 0, Strategy.MIN_ACC: 1, Strategy.MIN_JERK: 2, Strategy.MIN_JERK_STOP: 2, Strategy.SAFE: 2,
         Strategy.RUCKIG: 2}


def matches(a: KinematicState, b: KinematicState, order: int, tol: float) -> bool:
    ok = np.allclose(a.pos_ned_m, b.pos_ned_m, atol=tol)
    if order >= 1:
        ok &= np.allclose(a.vel_ned_m_s, b.vel_ned_m_s, atol=tol)
    if order >= 2:
        ok &= np.allclose(a.acc_ned_m_s2, b.acc_ned_m_s2, atol=tol)
    return bool(ok)


@given(st.sampled_from(POLY), pos, vel, acc, gate, yaws)
def test_start_and_gate_boundary_conditions(strategy, p, v, a, g, gyaw) -> None:
    start = KinematicState(p, v, a)
    traj = plan(strategy, start, g, gyaw)
    assert matches(traj.sample(0.0), start, ORDER[strategy], 1e-9)
    if strategy is Strategy.SAFE:
        end = traj.sample(traj.duration_s)
        assert np.allclose(end.vel_ned_m_s, 0, atol=1e-9) and np.allclose(end.acc_ned_m_s2, 0, atol=1e-9)
        return
    t_gate = traj.segments[0].duration_s
    at_gate = traj.sample(t_gate)
    assert np.allclose(at_gate.pos_ned_m, g, atol=1e-9)
    if ORDER[strategy] >= 1:
        to_gate = g - p
        dist = float(np.linalg.norm(to_gate))
        speed = pass_speed(TIME_ALLOCATION[strategy], dist, float(v @ to_gate) / dist if dist > 1e-9 else 0.0)
        assert speed <= TIME_ALLOCATION[strategy].speed_m_s + 1e-12
        assert np.allclose(at_gate.vel_ned_m_s, speed * np.array([math.cos(gyaw), math.sin(gyaw), 0]), atol=1e-9)


@given(st.sampled_from(POLY + [Strategy.RUCKIG]), st.sampled_from(POLY + [Strategy.RUCKIG]), pos, vel, gate, yaws,
       st.floats(0.0, 0.5))
@settings(max_examples=150)
def test_replanning_keeps_the_commanded_state_continuous(first, second, p, v, g, gyaw, dt) -> None:
    """Replan from the old plan's commanded state at 'now': the new plan starts exactly there."""
    traj = plan(first, KinematicState(p, v, np.zeros(3)), g, gyaw)
    now = traj.sample(dt)
    new = plan(second, now, g, gyaw)
    assert matches(new.sample(0.0), now, ORDER[second], 1e-6 if second is Strategy.RUCKIG else 1e-9)


@given(pos, vel, acc, gate, yaws)
def test_min_jerk_stop_ends_at_rest(p, v, a, g, gyaw) -> None:
    traj = plan(Strategy.MIN_JERK_STOP, KinematicState(p, v, a), g, gyaw)
    end = traj.sample(traj.duration_s)
    assert np.allclose(end.vel_ned_m_s, 0.0, atol=1e-9) and np.allclose(end.acc_ned_m_s2, 0.0, atol=1e-9)
    exit_pt = g + TIME_ALLOCATION[Strategy.MIN_JERK_STOP].exit_m * np.array([math.cos(gyaw), math.sin(gyaw), 0])
    assert np.allclose(end.pos_ned_m, exit_pt, atol=1e-9)


@given(pos, vel, acc, gate, yaws)
def test_approach_starts_on_the_commanded_state_and_ends_on_the_goal_at_rest(p, v, a, g, yaw) -> None:
    start = KinematicState(p, v, a)
    traj = approach(start, g, 0.5, TIME_ALLOCATION[Strategy.SAFE].accel_m_s2, yaw)
    assert traj.strategy is Strategy.SAFE and traj.yaw_rad == yaw
    assert matches(traj.sample(0.0), start, 2, 1e-9)
    end = traj.sample(traj.duration_s)
    assert np.allclose(end.pos_ned_m, g, atol=1e-9)
    assert np.allclose(end.vel_ned_m_s, 0.0, atol=1e-9) and np.allclose(end.acc_ned_m_s2, 0.0, atol=1e-9)


def test_ruckig_reaches_the_gate_within_limits() -> None:
    start = KinematicState(np.array([0.0, 0, -2]), np.array([1.0, 0, 0]), np.zeros(3))
    g = np.array([6.0, 1.0, -2.5])
    traj = plan(Strategy.RUCKIG, start, g, 0.1)
    end = traj.sample(traj.duration_s)
    assert np.allclose(end.pos_ned_m, g, atol=1e-6)
    speeds = [np.abs(traj.sample(t).vel_ned_m_s) for t in np.linspace(0, traj.duration_s, 50)]
    assert np.all(np.max(speeds, axis=0) <= np.array([4.0, 4.0, 2.0]) + 1e-6)


@given(st.sampled_from(POLY[:4]), st.floats(0.0, 30.0), st.floats(-5.0, 6.0))
def test_pass_speed_is_reachable_and_capped(strategy, d, v0) -> None:
    """v_pass ≤ the nominal speed and ≤ √(v0² + 2ad): the table's acceleration bounds the speed-up."""
    alloc = TIME_ALLOCATION[strategy]
    v = pass_speed(alloc, d, v0)
    assert 0.0 <= v <= alloc.speed_m_s + 1e-12
    assert v * v <= max(v0, 0.0) ** 2 + 2.0 * alloc.accel_m_s2 * d + 1e-9
    if d >= alloc.speed_m_s**2 / (2.0 * alloc.accel_m_s2):
        assert math.isclose(v, alloc.speed_m_s)  # far enough to reach it from rest: the nominal speed


def test_the_table_is_pareto_different() -> None:
    """No strategy is highest in both speed and acceleration (that would make one class win everywhere)."""
    polys = [TIME_ALLOCATION[s] for s in POLY[:4]]
    for a in polys:
        assert not all(a.speed_m_s >= b.speed_m_s and a.accel_m_s2 >= b.accel_m_s2 for b in polys)
