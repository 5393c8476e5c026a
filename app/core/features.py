"""The switcher's 17 features (paper §III-B) and the planner cost, as pure functions.

Features, in this order:
  0–2   Δposition: gate centre − drone, in the body frame (FRD), metres
  3–5   Δrotation: gate attitude − drone attitude as (Δroll, Δpitch, Δyaw), radians; gates stand
        upright, so Δroll = −roll, Δpitch = −pitch, Δyaw = φ wrapped to (−π, π]
  6–8   linear velocity in the body frame, m/s
  9–11  angular velocity (body rates p, q, r), rad/s
  12–15 CovNet variances σ²_r, σ²_θ, σ²_ψ, σ²_φ (DroNet's output order)
  16    σ²_sum
The paper does not say which frame its Δposition and velocities use; the body
frame makes the features independent of where the course lies in the world.
While CovNet warms up (fewer than 12 predictions), the variances are the
`WARMUP_VARIANCE` ceiling: the switcher must treat "unknown" as maximal
uncertainty.

Cost (paper §III-B, as written):
    L = √(Δx² + Δy² + Δz² + (|Δψ| − π/2)²) · T_arrival
plus `CRASH_PENALTY` for a crash or a missed gate within the horizon.
"""

from __future__ import annotations

import math

import numpy as np

from app.core.frames import FloatArray, rot_to_euler, wrap_pi

N_FEATURES = 17
FEATURE_NAMES: tuple[str, ...] = (
    "dpos_x_m", "dpos_y_m", "dpos_z_m", "droll_rad", "dpitch_rad", "dyaw_rad",
    "vel_x_m_s", "vel_y_m_s", "vel_z_m_s", "rate_p_rad_s", "rate_q_rad_s", "rate_r_rad_s",
    "var_r", "var_theta", "var_psi", "var_phi", "var_sum",
)
WARMUP_VARIANCE: tuple[float, float, float, float] = (25.0, 1.0, 1.0, 3.0)  # ~(5 m, 57°, 57°, 100°)²
CRASH_PENALTY = 1000.0


def features(drone_pos_ned_m: FloatArray, drone_rot_b2n: FloatArray, vel_ned_m_s: FloatArray,
             omega_body_rad_s: FloatArray, gate_pos_ned_m: FloatArray, gate_yaw_rad: float,
             variances: tuple[float, float, float, float] | None) -> FloatArray:
    """The 17-vector; `variances=None` means CovNet is still warming up."""
    rot_t = np.asarray(drone_rot_b2n, dtype=float).T
    dpos_body = rot_t @ (np.asarray(gate_pos_ned_m, float) - np.asarray(drone_pos_ned_m, float))
    roll, pitch, yaw = rot_to_euler(drone_rot_b2n)
    drot = np.array([-roll, -pitch, float(wrap_pi(gate_yaw_rad - yaw))])
    vel_body = rot_t @ np.asarray(vel_ned_m_s, float)
    var = np.asarray(WARMUP_VARIANCE if variances is None else variances, dtype=float)
    return np.concatenate([dpos_body, drot, vel_body, np.asarray(omega_body_rad_s, float), var, [var.sum()]])


def cost(delta_pos_m: FloatArray, delta_yaw_rad: float, t_arrival_s: float, crashed: bool) -> float:
    """L = √(|Δp|² + (|Δψ| − π/2)²) · T_arrival, plus CRASH_PENALTY for a crash or a miss."""
    d = np.asarray(delta_pos_m, dtype=float)
    yaw_term = abs(float(wrap_pi(delta_yaw_rad))) - math.pi / 2
    base = math.sqrt(float(d @ d) + yaw_term**2) * t_arrival_s
    return base + (CRASH_PENALTY if crashed else 0.0)
