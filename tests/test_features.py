"""The switcher's 17 features and the paper's cost."""

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from app.core import frames
from app.core.features import CRASH_PENALTY, FEATURE_NAMES, N_FEATURES, WARMUP_VARIANCE, cost, features

yaws = st.floats(-math.pi, math.pi)


def test_layout_and_warm_up() -> None:
    f = features(np.zeros(3), np.eye(3), np.zeros(3), np.zeros(3), np.array([5.0, 0, -1]), 0.2, None)
    assert f.shape == (N_FEATURES,) == (len(FEATURE_NAMES),)
    assert np.allclose(f[12:16], WARMUP_VARIANCE) and math.isclose(f[16], sum(WARMUP_VARIANCE))
    assert np.allclose(f[:3], [5.0, 0.0, -1.0]) and math.isclose(f[5], 0.2)


@given(yaws, st.floats(-20, 20), st.floats(-20, 20))
def test_features_do_not_depend_on_where_the_course_lies(yaw, n, e) -> None:
    """Rotating and translating drone and gate together leaves the features unchanged."""
    rot0 = frames.euler_to_rot(0.1, -0.05, 0.3)
    args0 = (np.array([1.0, 2.0, -2.0]), rot0, np.array([2.0, 0.5, 0.1]), np.array([0.1, 0.0, 0.2]),
             np.array([7.0, 3.0, -2.5]), 0.5, (0.1, 0.01, 0.02, 0.05))
    f0 = features(*args0)
    rz = frames.rot_z(yaw)
    shift = np.array([n, e, 0.0])
    f1 = features(rz @ args0[0] + shift, rz @ rot0, rz @ args0[2], args0[3], rz @ args0[4] + shift, 0.5 + yaw,
                  args0[6])
    f1[5] = frames.wrap_pi(f1[5])
    assert np.allclose(f0, f1, atol=1e-9)


def test_cost_as_written() -> None:
    assert math.isclose(cost(np.array([3.0, 4.0, 0.0]), math.pi / 2, 2.0, False), 10.0)
    assert math.isclose(cost(np.zeros(3), 0.0, 1.0, False), math.pi / 2)
    assert math.isclose(cost(np.zeros(3), 0.0, 1.0, True), math.pi / 2 + CRASH_PENALTY)
    assert cost(np.array([1.0, 0, 0]), 0.0, 3.0, False) > cost(np.array([1.0, 0, 0]), 0.0, 2.0, False)
