"""Quadrotor rigid body: thrust and torque in, NED state out, integrated at ≥ 200 Hz.

Parameters approximate the paper's drone (F450 frame, 920 KV motors, 8045
props, 4S 5000 mAh LiPo):

| parameter          | value                  | unit    | why |
|--------------------|------------------------|---------|-----|
| mass               | 1.50                   | kg      | F450 0.28 + 4S 5 Ah 0.55 + motors, ESCs, FCU, Jetson |
| inertia (x, y, z)  | 0.0150, 0.0150, 0.0270 | kg m²   | F450-class estimates (arm 0.225 m) |
| arm length         | 0.225                  | m       | 450 mm motor-to-motor diagonal |
| max total thrust   | 36.8                   | N       | 4 × ~0.94 kgf (920 KV, 8045, 4S): T/W ≈ 2.5 |
| min total thrust   | 0.6                    | N       | idle spin |
| motor time const.  | 0.035                  | s       | first-order thrust lag |
| yaw torque / thrust| 0.016                  | m       | prop drag-to-thrust ratio |
| linear drag        | 0.30, 0.30, 0.45       | N s/m   | body-axis linear drag (frame + props) |
| battery            | 14.8 V nominal, 5.0 Ah | V, Ah   | 4S 5000 mAh; current ≈ thrust-based hover draw |

The model integrates with semi-implicit Euler. Ground contact is a hard floor
at d = 0 (the body origin rests there when landed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from app.core.frames import FloatArray, quat_to_rot, quat_to_rot_rows, rot_to_quat, rot_z

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class QuadParams:
    mass_kg: float = 1.50
    inertia_kg_m2: tuple[float, float, float] = (0.0150, 0.0150, 0.0270)
    arm_length_m: float = 0.225
    max_thrust_n: float = 36.8
    min_thrust_n: float = 0.6
    motor_time_constant_s: float = 0.035
    yaw_torque_per_thrust_m: float = 0.016
    drag_n_s_m: tuple[float, float, float] = (0.30, 0.30, 0.45)
    battery_voltage_v: float = 16.0
    battery_capacity_ah: float = 5.0
    hover_current_a: float = 14.0

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_n / (self.mass_kg * GRAVITY_M_S2)

    @cached_property
    def max_torque_nm_tuple(self) -> tuple[float, float, float]:
        return tuple(self.max_torque_nm.tolist())  # type: ignore[return-value]

    @property
    def max_torque_nm(self) -> FloatArray:
        # Roll/pitch: two motors on one side at most, at ~arm/√2 lever (X frame); yaw: drag torque.
        lever = self.arm_length_m / math.sqrt(2.0)
        rp = 0.5 * self.max_thrust_n * lever
        return np.array([rp, rp, 0.5 * self.max_thrust_n * self.yaw_torque_per_thrust_m])


@dataclass
class QuadState:
    """Mutable rigid-body state (the simulator's truth)."""

    pos_ned_m: FloatArray = field(default_factory=lambda: np.zeros(3))
    vel_ned_m_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    quat_wxyz: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_body_rad_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    acc_ned_m_s2: FloatArray = field(default_factory=lambda: np.zeros(3))
    thrust_n: float = 0.0
    on_ground: bool = True
    battery_used_ah: float = 0.0

    @property
    def rot_b2n(self) -> FloatArray:
        return quat_to_rot(self.quat_wxyz)

    def copy(self) -> QuadState:
        return replace(
            self,
            pos_ned_m=self.pos_ned_m.copy(),
            vel_ned_m_s=self.vel_ned_m_s.copy(),
            quat_wxyz=self.quat_wxyz.copy(),
            omega_body_rad_s=self.omega_body_rad_s.copy(),
            acc_ned_m_s2=self.acc_ned_m_s2.copy(),
        )


def initial_state(pos_ned_m: FloatArray, yaw_rad: float) -> QuadState:
    s = QuadState()
    s.pos_ned_m = np.asarray(pos_ned_m, dtype=float).copy()
    s.quat_wxyz = rot_to_quat(rot_z(yaw_rad))
    s.on_ground = s.pos_ned_m[2] >= -1e-6
    return s


@dataclass(frozen=True)
class StepResult:
    """What happened in one step that the referee cares about."""

    touched_ground: bool
    impact_speed_m_s: float


def step(
    state: QuadState,
    params: QuadParams,
    thrust_cmd_n: float,
    torque_cmd_nm: FloatArray,
    dt_s: float,
    wind_ned_m_s: FloatArray | None = None,
) -> StepResult:
    """Advance `state` in place by dt with the commanded collective thrust and body torque.

    Plain-float arithmetic: this runs at the physics rate (numpy's per-call cost on
    3-vectors would dominate the lock-step speed).
    """
    # Motor lag: T' = (T_cmd − T) / τ, clamped to the thrust range.
    t_cmd = min(max(float(thrust_cmd_n), 0.0), params.max_thrust_n)
    alpha = min(1.0, dt_s / params.motor_time_constant_s)
    thrust = state.thrust_n + alpha * (t_cmd - state.thrust_n)
    state.thrust_n = thrust
    tmax = params.max_torque_nm_tuple
    tq = [min(max(float(torque_cmd_nm[k]), -tmax[k]), tmax[k]) for k in range(3)]

    # J ω̇ = τ − ω × J ω
    jx, jy, jz = params.inertia_kg_m2
    wx, wy, wz = state.omega_body_rad_s.tolist()
    hx, hy, hz = jx * wx, jy * wy, jz * wz
    wx += (tq[0] - (wy * hz - wz * hy)) / jx * dt_s
    wy += (tq[1] - (wz * hx - wx * hz)) / jy * dt_s
    wz += (tq[2] - (wx * hy - wy * hx)) / jz * dt_s
    state.omega_body_rad_s = np.array([wx, wy, wz])

    # q ← q ⊗ exp(½ ω dt)
    qw, qx, qy, qz = state.quat_wxyz.tolist()
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wn * dt_s > 1e-12:
        half = 0.5 * wn * dt_s
        c, s = math.cos(half), math.sin(half) / wn
        dw, dx, dy, dz = c, wx * s, wy * s, wz * s
        qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz, qw * dx + qx * dw + qy * dz - qz * dy,
                          qw * dy - qx * dz + qy * dw + qz * dx, qw * dz + qx * dy - qy * dx + qz * dw)
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        state.quat_wxyz = np.array([qw, qx, qy, qz])

    r = quat_to_rot_rows(qw, qx, qy, qz)
    vn, ve, vd = state.vel_ned_m_s.tolist()
    an, ae, ad = (vn, ve, vd) if wind_ned_m_s is None else (
        vn - float(wind_ned_m_s[0]), ve - float(wind_ned_m_s[1]), vd - float(wind_ned_m_s[2]))
    # Linear drag in body axes: D_b = −c ⊙ (Rᵀ v_air)
    cx, cy, cz = params.drag_n_s_m
    db = (-cx * (r[0][0] * an + r[1][0] * ae + r[2][0] * ad),
          -cy * (r[0][1] * an + r[1][1] * ae + r[2][1] * ad),
          -cz * (r[0][2] * an + r[1][2] * ae + r[2][2] * ad) - thrust)
    # m a = m g ẑ + R (D_b + (0, 0, −T))
    m = params.mass_kg
    acc = [(r[k][0] * db[0] + r[k][1] * db[1] + r[k][2] * db[2]) / m for k in range(3)]
    acc[2] += GRAVITY_M_S2
    state.acc_ned_m_s2 = np.array(acc)
    vn, ve, vd = vn + acc[0] * dt_s, ve + acc[1] * dt_s, vd + acc[2] * dt_s
    state.vel_ned_m_s = np.array([vn, ve, vd])
    pn, pe, pd = state.pos_ned_m.tolist()
    state.pos_ned_m = np.array([pn + vn * dt_s, pe + ve * dt_s, pd + vd * dt_s])

    # Battery: current scales with thrust^1.5; hover draws hover_current_a.
    hover_thrust = m * GRAVITY_M_S2
    current_a = params.hover_current_a * (thrust / hover_thrust) ** 1.5 if thrust > 0 else 0.0
    state.battery_used_ah += current_a * dt_s / 3600.0

    return _ground_contact(state, params)


def _ground_contact(state: QuadState, params: QuadParams) -> StepResult:
    if state.pos_ned_m[2] < 0.0:
        state.on_ground = False
        return StepResult(False, 0.0)
    impact = float(np.linalg.norm(state.vel_ned_m_s)) if not state.on_ground else 0.0
    state.pos_ned_m[2] = 0.0
    # Resting on the floor: the ground cancels downward motion; friction stops sliding.
    state.vel_ned_m_s = np.array([state.vel_ned_m_s[0] * 0.5, state.vel_ned_m_s[1] * 0.5,
                                  min(state.vel_ned_m_s[2], 0.0)])
    weight = params.mass_kg * GRAVITY_M_S2
    if state.thrust_n < weight:
        # Not enough thrust to lift: sit level on the landing gear, keep heading.
        rot = quat_to_rot(state.quat_wxyz)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        state.quat_wxyz = rot_to_quat(rot_z(yaw))
        state.omega_body_rad_s = np.array([0.0, 0.0, 0.0])
        state.vel_ned_m_s = np.zeros(3)
        state.on_ground = True
    was_airborne = impact > 0.0
    return StepResult(was_airborne, impact)
