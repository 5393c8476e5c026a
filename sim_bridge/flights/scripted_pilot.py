"""A scripted pilot that knows the true gate poses: the simulator's own demo and test pilot.

It is not UDS: it reads the track file's exact gates, which a real flight
never has. It moves a carrot along a polyline (climb, then for every gate a
point before it, its centre and a point after it, along the gate normal) at a
constant speed, and outputs position + velocity feed-forward setpoints with the
yaw facing the direction of travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.frames import FloatArray
from sim_bridge.world.controller import Setpoint
from sim_bridge.world.tracks import Track


@dataclass(frozen=True)
class PilotConfig:
    speed_m_s: float = 2.0
    approach_m: float = 1.5
    climb_m: float = 2.0


class ScriptedPilot:
    def __init__(self, track: Track, config: PilotConfig = PilotConfig()) -> None:
        self.config = config
        start = track.start.pos
        first = track.gates[0].pos
        pts: list[FloatArray] = [start, np.array([start[0], start[1], first[2]])]
        for gate in track.gates:
            n = gate.normal_ned
            pts += [gate.pos - config.approach_m * n, gate.pos, gate.pos + config.approach_m * n]
        self.waypoints_ned_m = np.array(pts)
        # A Catmull–Rom spline through the waypoints, tabulated densely and re-sampled by arc length,
        # so the carrot moves at constant speed with smooth velocity and acceleration feed-forward.
        dense = _catmull_rom(self.waypoints_ned_m, samples_per_segment=60)
        seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
        cum = np.concatenate(([0.0], np.cumsum(seg)))
        self.length_m = float(cum[-1])
        self._ds = 0.05
        s_grid = np.arange(0.0, self.length_m + self._ds, self._ds)
        self._path = np.stack([np.interp(s_grid, cum, dense[:, k]) for k in range(3)], axis=1)
        self._tangent = np.gradient(self._path, self._ds, axis=0)
        self._curv = np.gradient(self._tangent, self._ds, axis=0)
        self.duration_s = self.length_m / config.speed_m_s
        self._yaw0 = track.start.yaw_rad

    def setpoint(self, t_s: float) -> Setpoint:
        """Carrot at arc length v·t; holds the last point at the end."""
        v = self.config.speed_m_s
        s = min(max(t_s, 0.0) * v, self.length_m)
        i = min(int(round(s / self._ds)), len(self._path) - 1)
        moving = s < self.length_m
        tangent = self._tangent[i]
        vel = tangent * v if moving else np.zeros(3)
        acc = self._curv[i] * v * v if moving else np.zeros(3)
        return Setpoint(pos_ned_m=self._path[i].copy(), vel_ned_m_s=vel, acc_ned_m_s2=acc,
                        yaw_rad=self._yaw_at(i))

    def _yaw_at(self, i: int) -> float:
        # Face the direction of travel; on vertical parts keep the next horizontal heading.
        for j in range(i, len(self._tangent)):
            d = self._tangent[j]
            if math.hypot(d[0], d[1]) > 0.3:
                return math.atan2(d[1], d[0])
        return self._yaw0


def _catmull_rom(points: FloatArray, samples_per_segment: int) -> FloatArray:
    """Uniform Catmull–Rom spline through every point (end points duplicated)."""
    p = np.vstack([points[0], points, points[-1]])
    u = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for k in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[k - 1], p[k], p[k + 1], p[k + 2]
        # P(u) = ½[2p1 + (−p0+p2)u + (2p0−5p1+4p2−p3)u² + (−p0+3p1−3p2+p3)u³]
        out.append(0.5 * (2 * p1 + (-p0 + p2) * u + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u**2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3))
    out.append(points[-1][None, :])
    return np.vstack(out)
