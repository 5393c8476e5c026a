"""Frame conventions (NED world, FRD body, OpenCV camera): round trips and the spherical gate pose."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.core import frames

angles = st.floats(-math.pi, math.pi, allow_nan=False)
small = st.floats(-1.4, 1.4, allow_nan=False)
coord = st.floats(-30, 30, allow_nan=False)


@given(small, small, angles)
def test_euler_rot_quat_round_trip(roll: float, pitch: float, yaw: float) -> None:
    rot = frames.euler_to_rot(roll, pitch, yaw)
    assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.allclose(frames.quat_to_rot(frames.rot_to_quat(rot)), rot, atol=1e-9)
    r2, p2, y2 = frames.rot_to_euler(rot)
    assert np.allclose([r2, p2], [roll, pitch], atol=1e-9)
    assert abs(frames.wrap_pi(y2 - yaw)) < 1e-9


@given(coord, coord, coord)
def test_spherical_round_trip(x: float, y: float, z: float) -> None:
    p = np.array([x, y, z])
    if np.linalg.norm(p) < 1e-3:
        return
    r, theta, psi = frames.cart_to_spherical(p)
    assert 0 <= theta <= math.pi
    assert np.allclose(frames.spherical_to_cart(r, theta, psi), p, atol=1e-9)


def test_gate_straight_ahead_has_theta_half_pi() -> None:
    r, theta, psi, phi = frames.gate_pose_body(np.zeros(3), np.eye(3), np.array([5.0, 0, 0]), 0.3)
    assert math.isclose(r, 5.0) and math.isclose(theta, math.pi / 2) and psi == 0.0
    assert math.isclose(phi, 0.3)


def test_gate_to_the_right_and_below() -> None:
    # FRD: +y is right, +z is down: a gate right and below has ψ > 0 and θ < π/2.
    _, theta, psi, _ = frames.gate_pose_body(np.zeros(3), np.eye(3), np.array([4.0, 1.0, 1.0]), 0.0)
    assert psi > 0 and theta < math.pi / 2


@given(coord, coord, st.floats(-8, -0.5), angles, small, small, angles)
def test_gate_world_from_pose_inverts_gate_pose(n, e, d, gate_yaw, roll, pitch, yaw) -> None:
    drone = np.array([0.3, -0.2, -2.0])
    rot = frames.euler_to_rot(roll * 0.5, pitch * 0.5, yaw)
    gate = np.array([n, e, d])
    if np.linalg.norm(gate - drone) < 1e-2:
        return
    pose = frames.gate_pose_body(drone, rot, gate, gate_yaw)
    pos, g_yaw = frames.gate_world_from_pose(*pose, drone, rot)
    assert np.allclose(pos, gate, atol=1e-8)
    assert abs(frames.wrap_pi(g_yaw - gate_yaw)) < 1e-9


def test_camera_rotation_level_and_tilted() -> None:
    level = frames.body_to_camera_rot(0.0)
    assert np.allclose(level @ np.array([1.0, 0, 0]), [0, 0, 1])  # body forward → camera z
    assert np.allclose(level @ np.array([0, 1.0, 0]), [1, 0, 0])  # body right → camera x
    tilt = math.radians(20)
    cam = frames.body_to_camera_rot(tilt)
    # A point 20° above the nose (−z is up in FRD) lies on the tilted optical axis.
    up_dir = np.array([math.cos(tilt), 0.0, -math.sin(tilt)])
    assert np.allclose(cam @ up_dir, [0, 0, 1], atol=1e-12)


def test_jacobian_matches_finite_difference() -> None:
    r, th, ps = 4.0, 1.2, -0.4
    jac = frames.spherical_jacobian(r, th, ps)
    eps = 1e-6
    num = np.column_stack([
        (frames.spherical_to_cart(r + eps, th, ps) - frames.spherical_to_cart(r - eps, th, ps)) / (2 * eps),
        (frames.spherical_to_cart(r, th + eps, ps) - frames.spherical_to_cart(r, th - eps, ps)) / (2 * eps),
        (frames.spherical_to_cart(r, th, ps + eps) - frames.spherical_to_cart(r, th, ps - eps)) / (2 * eps),
    ])
    assert np.allclose(jac, num, atol=1e-6)


def test_wrap_pi_range() -> None:
    vals = frames.wrap_pi(np.linspace(-20, 20, 1001))
    assert np.all(vals > -math.pi - 1e-12) and np.all(vals <= math.pi + 1e-12)
    assert math.isclose(frames.wrap_pi(-math.pi), math.pi)


def test_geodetic_offsets() -> None:
    lat, lon, alt = frames.ned_to_geodetic(np.array([111.32, 0.0, -5.0]), 41.0, 29.0, 60.0)
    assert abs(lat - 41.0 - 0.001) < 2e-6 and lon == 29.0 and alt == 65.0
