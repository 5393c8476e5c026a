"""World-frame gate estimate: inverse of the gate pose, covariance mapping, and the filter."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.core import frames
from app.core.gate_filter import FilterConfig, GateEstimator, kf_update, measurement

small = st.floats(-0.5, 0.5)
yaws = st.floats(-math.pi, math.pi)


@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(-6, -1), yaws, small, small, yaws)
def test_measurement_inverts_ground_truth(n, e, d, gate_yaw, roll, pitch, yaw) -> None:
    drone = np.array([1.0, -2.0, -2.5])
    rot = frames.euler_to_rot(roll, pitch, yaw)
    gate = np.array([n, e, d])
    if np.linalg.norm(gate - drone) < 0.1:
        return
    pose = frames.gate_pose_body(drone, rot, gate, gate_yaw)
    m = measurement(pose, (0.01, 1e-4, 1e-4, 1e-3), drone, rot)
    assert np.allclose(m.pos_ned_m, gate, atol=1e-8)
    assert abs(frames.wrap_pi(m.yaw_rad - gate_yaw)) < 1e-9
    assert np.all(np.linalg.eigvalsh(m.cov_ned_m2) > 0)


def test_range_variance_lies_along_the_line_of_sight() -> None:
    rot = np.eye(3)
    pose = frames.gate_pose_body(np.zeros(3), rot, np.array([5.0, 0, 0]), 0.0)
    m = measurement(pose, (0.25, 1e-6, 1e-6, 1e-3), np.zeros(3), rot)
    w, v = np.linalg.eigh(m.cov_ned_m2)
    assert math.isclose(w[-1], 0.25, rel_tol=1e-6)
    assert abs(abs(v[0, -1]) - 1.0) < 1e-9  # largest axis = north = line of sight


def test_pure_update_matches_filterpy_class() -> None:
    rng = np.random.default_rng(3)
    est = GateEstimator(FilterConfig(process_noise_m2_s=0.0))
    prior = np.array([5.0, 1.0, -2.0])
    est.reset(prior, 0.0)
    x, p = prior.copy(), np.eye(3) * FilterConfig().initial_var_m2
    for _ in range(20):
        r = np.diag(rng.uniform(0.05, 0.2, size=3))
        z = prior + rng.normal(size=3) * np.sqrt(np.diag(r)) * 0.5
        from app.core.gate_filter import GateMeasurement
        assert est.update(GateMeasurement(z, r, 0.0, 0.01))
        x, p, _ = kf_update(x, p, z, r)
    assert np.allclose(est.pos_ned_m, x, atol=1e-10) and np.allclose(est.cov_ned_m2, p, atol=1e-10)


def test_filter_converges_and_rejects_outliers() -> None:
    rng = np.random.default_rng(4)
    gate = np.array([8.0, 2.0, -2.0])
    est = GateEstimator()
    est.reset(gate + np.array([2.0, -1.5, 0.5]), 0.3)  # a rough prior from the track file
    rot = np.eye(3)
    drone = np.zeros(3)
    for _ in range(60):
        est.predict(1 / 15)
        pose = frames.gate_pose_body(drone, rot, gate + rng.normal(scale=0.1, size=3), 0.1)
        est.update(measurement(pose, (0.01, 2e-4, 2e-4, 1e-3), drone, rot))
    assert np.linalg.norm(est.pos_ned_m - gate) < 0.1
    assert abs(est.yaw_rad - 0.1) < 0.05
    before = est.rejected
    assert before <= 3  # the 99 % gate rejects about 1 in 100 consistent measurements
    far = frames.gate_pose_body(drone, rot, gate + np.array([0.0, 6.0, 0.0]), 0.1)
    assert not est.update(measurement(far, (0.01, 1e-4, 1e-4, 1e-3), drone, rot))
    assert est.rejected == before + 1
    # The same disagreement again and again is not an outlier: the filter restarts from the measurements.
    for _ in range(3):
        est.update(measurement(far, (0.01, 1e-4, 1e-4, 1e-3), drone, rot))
    assert est.reacquired == 1
    assert np.linalg.norm(est.pos_ned_m - (gate + np.array([0.0, 6.0, 0.0]))) < 0.2
