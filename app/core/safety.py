"""Limits every setpoint passes before it is sent: finite values, the geofence, speed and tilt.

Pure functions over numpy arrays (NED metres, origin at home). The geofence is a box or a cylinder
around home, with an altitude ceiling and a floor just above the ground; `course` builds a box around
the gates and the start point, grown by a margin.

    limit_setpoint(sp, limits, fallback) order:
      1. anything non-finite (or absurdly large) → hover at `fallback` (the last good target), at rest;
      2. position clamped into the fence; a velocity component pointing out of a face it touches is zeroed;
      3. |v| ≤ max_speed (scaled, direction kept);
      4. |a_horizontal| ≤ g·tan(max_tilt) (a multicopter tilts to accelerate sideways: a = g·tan(tilt)),
         and a_down in [−g, g/2] (climb at most 1 g extra thrust, descend at most at half a g).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import FloatArray
from app.core.modes import NamedEnum

G_M_S2 = 9.81
FLOOR_ALT_M = 0.3  # setpoints never ask for less than this height above home
SANE_ABS = 1e4  # a component larger than this (10 km, 10 km/s) is garbage, treated like NaN


class GeofenceKind(NamedEnum):
    COURSE = "course"  # a box around the gates and the start, grown by a margin
    BOX = "box"  # north, east and altitude limits relative to home
    CYLINDER = "cylinder"  # a radius around home, and an altitude limit


@dataclass(frozen=True)
class Fence:
    """Box: `min_ned_m`..`max_ned_m`. Cylinder: horizontal distance from home ≤ radius_m, and the box's down range."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]
    radius_m: float = math.inf

    def contains(self, pos_ned_m: FloatArray, margin_m: float = 0.0) -> bool:
        # Three floats, not numpy: this runs at the setpoint rate.
        p = [float(c) for c in np.ravel(pos_ned_m)]
        if len(p) != 3 or not all(math.isfinite(c) for c in p):
            return False
        bounds = zip(p, self.min_ned_m, self.max_ned_m, strict=True)
        if any(c < lo - margin_m or c > hi + margin_m for c, lo, hi in bounds):
            return False
        return bool(math.hypot(p[0], p[1]) <= self.radius_m + margin_m)

    def clamp(self, pos_ned_m: FloatArray) -> FloatArray:
        p = np.clip(np.asarray(pos_ned_m, float), self.min_ned_m, self.max_ned_m)
        r = math.hypot(p[0], p[1])
        if r > self.radius_m:
            p[:2] *= self.radius_m / r
        return p


def box_fence(north_m: tuple[float, float], east_m: tuple[float, float], alt_max_m: float) -> Fence:
    return Fence((north_m[0], east_m[0], -alt_max_m), (north_m[1], east_m[1], -FLOOR_ALT_M))


def cylinder_fence(radius_m: float, alt_max_m: float) -> Fence:
    return Fence((-radius_m, -radius_m, -alt_max_m), (radius_m, radius_m, -FLOOR_ALT_M), radius_m)


def course_fence(points_ned_m: FloatArray, margin_m: float, ceiling_margin_m: float = 3.0) -> Fence:
    """A box around the course's points (gates, start), `margin_m` wider, `ceiling_margin_m` above the
    highest gate."""
    pts = np.asarray(points_ned_m, float).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return Fence((float(lo[0] - margin_m), float(lo[1] - margin_m), float(lo[2] - ceiling_margin_m)),
                 (float(hi[0] + margin_m), float(hi[1] + margin_m), -FLOOR_ALT_M))


@dataclass(frozen=True)
class Limits:
    fence: Fence
    max_speed_m_s: float
    max_tilt_rad: float


@dataclass(frozen=True)
class LimitedSetpoint:
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    acc_ned_m_s2: FloatArray
    yaw_rad: float
    limited: tuple[str, ...]  # which limits acted: non_finite, geofence, speed, tilt


def limit_setpoint(pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, acc_ned_m_s2: FloatArray, yaw_rad: float,
                   limits: Limits, fallback_pos_ned_m: FloatArray, fallback_yaw_rad: float) -> LimitedSetpoint:
    p = np.asarray(pos_ned_m, float)
    v = np.asarray(vel_ned_m_s, float)
    a = np.asarray(acc_ned_m_s2, float)
    flags: list[str] = []
    # Plain floats where they are cheaper than numpy's per-call cost: this runs at the setpoint rate.
    # NaN fails too (a comparison with NaN is false).
    sane = all(abs(x) <= SANE_ABS for x in (*p.ravel().tolist(), *v.ravel().tolist(), *a.ravel().tolist())) \
        and abs(yaw_rad) <= SANE_ABS
    if not sane:
        p = np.asarray(fallback_pos_ned_m, float).copy()
        if not np.all(np.isfinite(p)):
            raise ValueError("limit_setpoint: the fallback position is not finite")
        v, a = np.zeros(3), np.zeros(3)
        yaw_rad = fallback_yaw_rad if math.isfinite(fallback_yaw_rad) else 0.0
        flags.append("non_finite")
    clamped = limits.fence.clamp(p)
    if not all(abs(c - x) <= 1e-9 + 1e-5 * abs(x)  # np.allclose(clamped, p, atol=1e-9)
               for c, x in zip(clamped.tolist(), p.tolist(), strict=True)):
        lo, hi = np.asarray(limits.fence.min_ned_m), np.asarray(limits.fence.max_ned_m)
        v = v.copy()
        a = a.copy()
        for i in range(3):  # no velocity or acceleration further out of a face the target sits on
            if (clamped[i] <= lo[i] + 1e-9 and v[i] < 0) or (clamped[i] >= hi[i] - 1e-9 and v[i] > 0):
                v[i] = 0.0
            if (clamped[i] <= lo[i] + 1e-9 and a[i] < 0) or (clamped[i] >= hi[i] - 1e-9 and a[i] > 0):
                a[i] = 0.0
        r = math.hypot(clamped[0], clamped[1])
        if r >= limits.fence.radius_m - 1e-9 and r > 0:
            out = np.array([clamped[0], clamped[1], 0.0]) / r
            v -= max(0.0, float(v @ out)) * out
            a -= max(0.0, float(a @ out)) * out
        p = clamped
        flags.append("geofence")
    speed = math.sqrt(float(v.dot(v)))  # np.linalg.norm(v), bit for bit
    if speed > limits.max_speed_m_s:
        v = v * (limits.max_speed_m_s / speed)
        flags.append("speed")
    a_h_max = G_M_S2 * math.tan(limits.max_tilt_rad)
    a_h = math.hypot(a[0], a[1])
    tilt = False
    if a_h > a_h_max:
        a = np.array([a[0] * a_h_max / a_h, a[1] * a_h_max / a_h, a[2]])
        tilt = True
    if not -G_M_S2 <= a[2] <= 0.5 * G_M_S2:
        a = np.array([a[0], a[1], float(np.clip(a[2], -G_M_S2, 0.5 * G_M_S2))])
        tilt = True
    if tilt:
        flags.append("tilt")
    return LimitedSetpoint(p, v, a, float(yaw_rad), tuple(flags))
