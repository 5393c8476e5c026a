"""Every frame conversion in UDS lives here.

World: NED, metres, origin at home (PX4 LOCAL_POSITION_NED). Body: FRD.
Camera: OpenCV (x right, y down, z forward), mounted forward with a pitch-up
tilt. Quaternions are (w, x, y, z) and rotate body vectors into NED.
Angles are radians everywhere; degrees appear only at the MAVSDK edge.

Gate pose (paper §II) is the gate centre relative to the drone, in the body
frame, in standard spherical coordinates:

    r = |p|,  θ = arccos(z / r),  ψ = atan2(y, x)
    x = r sinθ cosψ,  y = r sinθ sinψ,  z = r cosθ

and φ = gate yaw − drone yaw wrapped to (−π, π]. The paper's Eq. 1
(x = r sinθ sinψ, y = r sinθ cosψ, z = r cos ψ) and Eq. 2
(θ = arctan(√(x²+y²)/r)) disagree with each other and with this; they are
typos, and this module uses the standard convention above. With FRD, a gate
straight ahead has θ = π/2, ψ = 0; θ < π/2 means the gate is below the drone.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

EARTH_RADIUS_M = 6_378_137.0


def wrap_pi(angle_rad: float | FloatArray) -> float | FloatArray:
    """Wrap to (−π, π]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def rot_z(yaw_rad: float) -> FloatArray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_rot(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Body(FRD)→NED rotation, ZYX (yaw, pitch, roll) as PX4 uses."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rot_to_euler(rot_b2n: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians from a body→NED rotation (ZYX)."""
    pitch = -math.asin(max(-1.0, min(1.0, float(rot_b2n[2, 0]))))
    roll = math.atan2(float(rot_b2n[2, 1]), float(rot_b2n[2, 2]))
    yaw = math.atan2(float(rot_b2n[1, 0]), float(rot_b2n[0, 0]))
    return roll, pitch, yaw


def quat_to_rot(q_wxyz: FloatArray) -> FloatArray:
    return np.array(quat_to_rot_rows(*np.asarray(q_wxyz, dtype=float).tolist()))


def quat_to_rot_rows(w: float, x: float, y: float, z: float) -> tuple[tuple[float, float, float], ...]:
    """The rotation matrix as nested float tuples (for per-physics-tick code that avoids numpy)."""
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def rot_to_quat(rot: FloatArray) -> FloatArray:
    """Rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0 (Shepperd's method)."""
    m = rot
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    qa = np.array(q, dtype=float)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0 else -qa


def cart_to_spherical(p_body_m: FloatArray) -> tuple[float, float, float]:
    """(r, θ, ψ): r = |p|, θ = arccos(z/r), ψ = atan2(y, x) (standard convention, not paper Eq. 2)."""
    x, y, z = (float(v) for v in p_body_m)
    rho = math.hypot(x, y)
    r = math.hypot(rho, z)
    if r < 1e-12:
        return 0.0, math.pi / 2, 0.0
    # θ = arccos(z/r), computed as atan2(ρ, z): arccos loses precision near the poles.
    theta = math.atan2(rho, z)
    psi = math.atan2(y, x)
    return r, theta, psi


def spherical_to_cart(r_m: float, theta_rad: float, psi_rad: float) -> FloatArray:
    """x = r sinθ cosψ, y = r sinθ sinψ, z = r cosθ (standard convention, not paper Eq. 1)."""
    st = math.sin(theta_rad)
    return np.array([r_m * st * math.cos(psi_rad), r_m * st * math.sin(psi_rad), r_m * math.cos(theta_rad)])


def spherical_jacobian(r_m: float, theta_rad: float, psi_rad: float) -> FloatArray:
    """∂(x, y, z)/∂(r, θ, ψ): maps spherical variances to Cartesian covariance, J Σ Jᵀ."""
    st, ct = math.sin(theta_rad), math.cos(theta_rad)
    sp, cp = math.sin(psi_rad), math.cos(psi_rad)
    return np.array(
        [
            [st * cp, r_m * ct * cp, -r_m * st * sp],
            [st * sp, r_m * ct * sp, r_m * st * cp],
            [ct, -r_m * st, 0.0],
        ]
    )


def ned_to_body(vec_ned: FloatArray, rot_b2n: FloatArray) -> FloatArray:
    return rot_b2n.T @ np.asarray(vec_ned, dtype=float)


def body_to_ned(vec_body: FloatArray, rot_b2n: FloatArray) -> FloatArray:
    return rot_b2n @ np.asarray(vec_body, dtype=float)


def gate_pose_body(
    drone_pos_ned_m: FloatArray,
    drone_rot_b2n: FloatArray,
    gate_pos_ned_m: FloatArray,
    gate_yaw_rad: float,
) -> tuple[float, float, float, float]:
    """Ground-truth (r, θ, ψ, φ) of a gate as DroNet should predict it."""
    rel_body = ned_to_body(np.asarray(gate_pos_ned_m) - np.asarray(drone_pos_ned_m), drone_rot_b2n)
    r, theta, psi = cart_to_spherical(rel_body)
    drone_yaw = rot_to_euler(drone_rot_b2n)[2]
    phi = float(wrap_pi(gate_yaw_rad - drone_yaw))
    return r, theta, psi, phi


def gate_world_from_pose(
    r_m: float,
    theta_rad: float,
    psi_rad: float,
    phi_rad: float,
    drone_pos_ned_m: FloatArray,
    drone_rot_b2n: FloatArray,
) -> tuple[FloatArray, float]:
    """Inverse of gate_pose_body: gate centre in NED and gate yaw (paper §II-A)."""
    p_body = spherical_to_cart(r_m, theta_rad, psi_rad)
    gate_pos = np.asarray(drone_pos_ned_m, dtype=float) + body_to_ned(p_body, drone_rot_b2n)
    yaw = float(wrap_pi(rot_to_euler(drone_rot_b2n)[2] + phi_rad))
    return gate_pos, yaw


# Body FRD → camera (x right, y down, z forward) for an untilted camera.
_BODY_TO_CAM_LEVEL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def body_to_camera_rot(tilt_up_rad: float) -> FloatArray:
    """Rotation taking body-frame vectors to camera-frame vectors, camera pitched up by tilt."""
    # Nose-up pitch by α in FRD is R_y(α); body vectors expressed in the tilted frame are R_y(α)ᵀ v.
    c, s = math.cos(tilt_up_rad), math.sin(tilt_up_rad)
    ry_t = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    return _BODY_TO_CAM_LEVEL @ ry_t


def ned_to_geodetic(
    pos_ned_m: FloatArray, home_lat_deg: float, home_lon_deg: float, home_alt_m: float
) -> tuple[float, float, float]:
    """Flat-earth (lat°, lon°, alt m AMSL); accurate to cm over a race course."""
    n, e, d = (float(v) for v in pos_ned_m)
    lat = home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
    lon = home_lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(home_lat_deg))))
    return lat, lon, home_alt_m - d
