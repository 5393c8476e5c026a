"""Setpoint limits (property tests) and the watchdog (real thread, synthetic and real clocks)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.safety import G_M_S2, Fence, Limits, box_fence, course_fence, cylinder_fence, limit_setpoint
from app.flight.watchdog import Watchdog

FENCE = box_fence((-10.0, 30.0), (-20.0, 20.0), 8.0)
LIMITS = Limits(FENCE, max_speed_m_s=6.0, max_tilt_rad=math.radians(35.0))
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
finite = st.floats(-1e6, 1e6)
vec = st.lists(anything, min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(vec, vec, vec, anything)
def test_every_limited_setpoint_is_finite_inside_the_fence_and_within_limits(p: list[float], v: list[float],
                                                                               a: list[float], yaw: float) -> None:
    sp = limit_setpoint(np.array(p), np.array(v), np.array(a), yaw, LIMITS, np.array([0.0, 0.0, -2.0]), 0.0)
    for arr in (sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2):
        assert np.all(np.isfinite(arr))
    assert math.isfinite(sp.yaw_rad)
    assert FENCE.contains(sp.pos_ned_m, margin_m=1e-9)
    assert np.linalg.norm(sp.vel_ned_m_s) <= 6.0 + 1e-9
    assert math.hypot(*sp.acc_ned_m_s2[:2]) <= G_M_S2 * math.tan(math.radians(35.0)) + 1e-9
    assert -G_M_S2 - 1e-9 <= sp.acc_ned_m_s2[2] <= 0.5 * G_M_S2 + 1e-9


@settings(max_examples=200, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(st.floats(-5, 5), min_size=3, max_size=3))
def test_a_setpoint_inside_every_limit_passes_unchanged(p: list[float], v: list[float]) -> None:
    pos = FENCE.clamp(np.array(p))
    vel = np.array(v) * min(1.0, 5.0 / max(1e-9, float(np.linalg.norm(v))))
    if not FENCE.contains(pos, margin_m=-1e-6):  # on a face: the outward velocity may be cut
        return
    sp = limit_setpoint(pos, vel, np.zeros(3), 0.3, LIMITS, np.zeros(3), 0.0)
    assert sp.limited == ()
    np.testing.assert_array_equal(sp.pos_ned_m, pos)
    np.testing.assert_array_equal(sp.vel_ned_m_s, vel)


def test_limits_name_what_acted() -> None:
    fb = np.array([1.0, 2.0, -3.0])
    rows = [
        ((np.array([np.nan, 0, -2]), np.zeros(3), np.zeros(3), 0.0), "non_finite"),
        ((np.array([100.0, 0, -2]), np.array([3.0, 0, 0]), np.zeros(3), 0.0), "geofence"),
        ((np.array([0.0, 0, -2]), np.array([10.0, 0, 0]), np.zeros(3), 0.0), "speed"),
        ((np.array([0.0, 0, -2]), np.zeros(3), np.array([30.0, 0, 0]), 0.0), "tilt"),
        ((np.array([0.0, 0, 5.0]), np.zeros(3), np.zeros(3), 0.0), "geofence"),  # below the floor
    ]
    for (p, v, a, yaw), flag in rows:
        sp = limit_setpoint(p, v, a, yaw, LIMITS, fb, 0.5)
        assert flag in sp.limited, (flag, sp.limited)
    nan_sp = limit_setpoint(np.array([np.nan, 0, -2]), np.zeros(3), np.zeros(3), math.inf, LIMITS, fb, 0.5)
    np.testing.assert_array_equal(nan_sp.pos_ned_m, fb)
    assert nan_sp.yaw_rad == 0.5
    out = limit_setpoint(np.array([100.0, 0, -2]), np.array([3.0, 1.0, 0]), np.zeros(3), 0.0, LIMITS, fb, 0.0)
    assert out.vel_ned_m_s[0] == 0.0 and out.vel_ned_m_s[1] == 1.0  # only the outward part is cut


def test_cylinder_and_course_fences() -> None:
    cyl = cylinder_fence(10.0, 5.0)
    assert cyl.contains(np.array([6.0, 6.0, -2.0])) and not cyl.contains(np.array([8.0, 8.0, -2.0]))
    assert np.hypot(*cyl.clamp(np.array([30.0, 40.0, -2.0]))[:2]) <= 10.0 + 1e-9
    fence = course_fence(np.array([[0.0, 0.0, 0.0], [10.0, 5.0, -2.5]]), margin_m=4.0)
    assert fence == Fence((-4.0, -4.0, -5.5), (14.0, 9.0, -0.3))
    assert not fence.contains(np.array([np.nan, 0.0, -1.0]))


def test_watchdog_trips_once_for_a_silent_channel() -> None:
    now = [0.0]
    trips: list[str] = []
    wd = Watchdog(0.3, trips.append, clock=lambda: now[0])
    wd.arm("streamer")
    wd.arm("perception")
    for t in np.arange(0.0, 1.0, 0.02):
        now[0] = float(t)
        wd.kick("streamer")
        if t < 0.5:
            wd.kick("perception")
        wd.check()
    assert trips == ["perception"]
    assert wd.tripped_at_s is not None and 0.77 <= wd.tripped_at_s <= 0.84
    wd.disarm()
    now[0] = 5.0
    assert wd.check() is None and trips == ["perception"]


def test_watchdog_thread_acts_while_the_caller_is_blocked() -> None:
    fired = threading.Event()
    wd = Watchdog(0.1, lambda _c: fired.set(), period_s=0.01).start()
    try:
        wd.arm("streamer")
        t0 = time.monotonic()
        time.sleep(0.5)  # the "event loop" is stalled: nobody kicks
        assert fired.wait(2.0)
        assert wd.tripped_at_s is not None and wd.tripped_at_s - t0 < 0.4
    finally:
        wd.stop()
