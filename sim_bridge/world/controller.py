"""PX4-like cascaded multicopter controller: position → velocity → acceleration/attitude → rates → torque.

It accepts the setpoint combinations PX4 accepts through
SET_POSITION_TARGET_LOCAL_NED: position (+ velocity / acceleration
feed-forward), velocity (+ acceleration feed-forward), acceleration only,
each with yaw or yaw rate. Gains are PX4 v1.14 defaults where PX4 has one
(MPC_XY_P, MPC_XY_VEL_*_ACC, MPC_Z_*, MC_*_P, MC_*RATE_*), otherwise tuned
for the rigid body in `dynamics.py`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.core.frames import FloatArray, quat_to_rot_rows, wrap_pi
from sim_bridge.world.dynamics import GRAVITY_M_S2, QuadParams, QuadState


@dataclass(frozen=True)
class Setpoint:
    """One trajectory setpoint in NED; None fields are ignored (PX4 type_mask semantics)."""

    pos_ned_m: FloatArray | None = None
    vel_ned_m_s: FloatArray | None = None
    acc_ned_m_s2: FloatArray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True)
class ControllerGains:
    pos_p_xy: float = 0.95          # MPC_XY_P
    pos_p_z: float = 1.0            # MPC_Z_P
    vel_p_xy: float = 1.8           # MPC_XY_VEL_P_ACC
    vel_i_xy: float = 0.4           # MPC_XY_VEL_I_ACC
    vel_d_xy: float = 0.2           # MPC_XY_VEL_D_ACC
    vel_p_z: float = 4.0            # MPC_Z_VEL_P_ACC
    vel_i_z: float = 2.0            # MPC_Z_VEL_I_ACC
    vel_max_xy_m_s: float = 12.0    # MPC_XY_VEL_MAX
    vel_max_up_m_s: float = 3.0     # MPC_Z_VEL_MAX_UP
    vel_max_down_m_s: float = 1.5   # MPC_Z_VEL_MAX_DN
    acc_max_xy_m_s2: float = 12.0
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    rate_max_rad_s: tuple[float, float, float] = (math.radians(220), math.radians(220), math.radians(200))
    rate_p: tuple[float, float, float] = (18.0, 18.0, 10.0)  # torque ≈ J · rate_p · rate error
    integrator_limit_m_s2: float = 3.0


@dataclass
class ControllerState:
    vel_integral: FloatArray = field(default_factory=lambda: np.zeros(3))
    prev_vel_err: FloatArray = field(default_factory=lambda: np.zeros(3))
    yaw_sp_rad: float | None = None

    def reset(self) -> None:
        self.vel_integral = np.zeros(3)
        self.prev_vel_err = np.zeros(3)


@dataclass(frozen=True)
class ControlOutput:
    thrust_n: float
    torque_nm: FloatArray
    acc_sp_ned_m_s2: FloatArray
    rates_sp_rad_s: FloatArray


def attitude_from_thrust_yaw(thrust_dir_up: FloatArray, yaw_rad: float) -> FloatArray:
    """Body→NED rotation whose −z axis is the thrust direction, with the given heading."""
    return np.array(_attitude_from_thrust_yaw(tuple(float(v) for v in thrust_dir_up), yaw_rad)).T


def _attitude_from_thrust_yaw(td: tuple[float, float, float], yaw_rad: float) -> tuple[tuple[float, ...], ...]:
    """Columns (b1, b2, b3) as rows; b3 = −thrust direction, b2 = b3 × x_c, b1 = b2 × b3."""
    b3 = (-td[0], -td[1], -td[2])
    xc = (math.cos(yaw_rad), math.sin(yaw_rad), 0.0)
    b2 = _cross(b3, xc)
    n = math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2) or 1e-9
    b2 = (b2[0] / n, b2[1] / n, b2[2] / n)
    b1 = _cross(b2, b3)
    return (b1, b2, b3)


def _cross(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def control(
    sp: Setpoint,
    state: QuadState,
    cstate: ControllerState,
    params: QuadParams,
    gains: ControllerGains,
    dt_s: float,
) -> ControlOutput:
    """One cascaded-controller update (PX4 PositionControl + AttitudeControl + RateControl).

    Written over plain floats: this runs at the physics rate, and numpy's per-call
    overhead on 3-vectors would dominate the lock-step simulator's speed.
    """
    r = quat_to_rot_rows(*state.quat_wxyz.tolist())
    yaw_now = math.atan2(r[1][0], r[0][0])
    if sp.yaw_rad is not None:
        cstate.yaw_sp_rad = float(sp.yaw_rad)
    elif sp.yaw_rate_rad_s is not None:
        base = yaw_now if cstate.yaw_sp_rad is None else cstate.yaw_sp_rad
        cstate.yaw_sp_rad = float(wrap_pi(base + sp.yaw_rate_rad_s * dt_s))
    elif cstate.yaw_sp_rad is None:
        cstate.yaw_sp_rad = yaw_now

    pos = state.pos_ned_m.tolist()
    vel = state.vel_ned_m_s.tolist()
    acc_ff = [0.0, 0.0, 0.0] if sp.acc_ned_m_s2 is None else [float(v) for v in sp.acc_ned_m_s2]
    # Position loop: v_sp = K_p (p_sp − p) + v_ff
    vel_sp: list[float] | None = None
    if sp.pos_ned_m is not None:
        psp = sp.pos_ned_m
        vel_sp = [gains.pos_p_xy * (float(psp[0]) - pos[0]), gains.pos_p_xy * (float(psp[1]) - pos[1]),
                  gains.pos_p_z * (float(psp[2]) - pos[2])]
        if sp.vel_ned_m_s is not None:
            vel_sp = [vel_sp[k] + float(sp.vel_ned_m_s[k]) for k in range(3)]
    elif sp.vel_ned_m_s is not None:
        vel_sp = [float(v) for v in sp.vel_ned_m_s]

    if vel_sp is not None:
        xy = math.hypot(vel_sp[0], vel_sp[1])
        if xy > gains.vel_max_xy_m_s:
            vel_sp[0] *= gains.vel_max_xy_m_s / xy
            vel_sp[1] *= gains.vel_max_xy_m_s / xy
        vel_sp[2] = _clip(vel_sp[2], -gains.vel_max_up_m_s, gains.vel_max_down_m_s)
        # Velocity loop: a_sp = K_p e + K_i ∫e + K_d ė + a_ff
        verr = [vel_sp[k] - vel[k] for k in range(3)]
        kp = (gains.vel_p_xy, gains.vel_p_xy, gains.vel_p_z)
        ki = (gains.vel_i_xy, gains.vel_i_xy, gains.vel_i_z)
        kd = (gains.vel_d_xy, gains.vel_d_xy, 0.0)
        integ = cstate.vel_integral.tolist()
        prev = cstate.prev_vel_err.tolist()
        lim = gains.integrator_limit_m_s2
        if not state.on_ground:
            integ = [_clip(integ[k] + ki[k] * verr[k] * dt_s, -lim, lim) for k in range(3)]
            cstate.vel_integral = np.array(integ)
        cstate.prev_vel_err = np.array(verr)
        acc_sp = [kp[k] * verr[k] + integ[k] + kd[k] * (verr[k] - prev[k]) / dt_s + acc_ff[k] for k in range(3)]
    else:
        acc_sp = acc_ff

    axy = math.hypot(acc_sp[0], acc_sp[1])
    if axy > gains.acc_max_xy_m_s2:
        acc_sp = [acc_sp[0] * gains.acc_max_xy_m_s2 / axy, acc_sp[1] * gains.acc_max_xy_m_s2 / axy, acc_sp[2]]

    # Thrust vector: F = m (a_sp − g ẑ); body −z points along F.
    m = params.mass_kg
    force = (m * acc_sp[0], m * acc_sp[1], m * (acc_sp[2] - GRAVITY_M_S2))
    fnorm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
    td = (force[0] / fnorm, force[1] / fnorm, force[2] / fnorm) if fnorm > 1e-6 else (0.0, 0.0, -1.0)
    if td[2] > -0.1:  # never ask for thrust pointing below the horizon
        td = (td[0], td[1], -0.1)
        n = math.sqrt(td[0] ** 2 + td[1] ** 2 + td[2] ** 2)
        td = (td[0] / n, td[1] / n, td[2] / n)
    # Tilt limit: the angle between thrust and world up stays ≤ tilt_max.
    cos_t = -td[2]
    if cos_t < math.cos(gains.tilt_max_rad):
        h = math.hypot(td[0], td[1]) or 1e-9
        st, ct = math.sin(gains.tilt_max_rad), math.cos(gains.tilt_max_rad)
        td = (st * td[0] / h, st * td[1] / h, -ct)
    # Collective thrust: the desired force projected on the current thrust axis (as PX4 does).
    body_up = (-r[0][2], -r[1][2], -r[2][2])
    thrust = _clip(force[0] * body_up[0] + force[1] * body_up[1] + force[2] * body_up[2],
                   params.min_thrust_n, params.max_thrust_n)

    # Attitude loop (geometric): e_R = ½ vee(R_spᵀ R − Rᵀ R_sp); ω_sp = −K e_R
    b = _attitude_from_thrust_yaw(td, cstate.yaw_sp_rad)  # b[j] is column j of R_sp
    # (R_spᵀ R)_ij = b_i · r_col_j
    rc = ((r[0][0], r[1][0], r[2][0]), (r[0][1], r[1][1], r[2][1]), (r[0][2], r[1][2], r[2][2]))

    def dot(u: tuple[float, ...], w: tuple[float, ...]) -> float:
        return u[0] * w[0] + u[1] * w[1] + u[2] * w[2]

    e_r = (0.5 * (dot(b[2], rc[1]) - dot(b[1], rc[2])),
           0.5 * (dot(b[0], rc[2]) - dot(b[2], rc[0])),
           0.5 * (dot(b[1], rc[0]) - dot(b[0], rc[1])))
    rmax = gains.rate_max_rad_s
    rates = [-gains.att_p[k] * e_r[k] for k in range(3)]
    if sp.yaw_rate_rad_s is not None and sp.yaw_rad is None:
        rates[2] += float(sp.yaw_rate_rad_s)
    rates = [_clip(rates[k], -rmax[k], rmax[k]) for k in range(3)]

    # Rate loop: τ = J K (ω_sp − ω) + ω × J ω
    inertia = params.inertia_kg_m2
    w = state.omega_body_rad_s.tolist()
    jw = (inertia[0] * w[0], inertia[1] * w[1], inertia[2] * w[2])
    gyro = _cross(w, jw)
    torque = np.array([inertia[k] * gains.rate_p[k] * (rates[k] - w[k]) + gyro[k] for k in range(3)])
    return ControlOutput(thrust, torque, np.array(acc_sp), np.array(rates))
