"""The last gate is passed, not assumed: the course ends beyond the gate, not at its estimated plane.

A scripted perception stands in for DroNet + CovNet (the subject here is the pipeline's bookkeeping, not
the networks): it sees the real gate, but short by `short_m` in range while the gate is farther than
`accurate_within_m` (a DroNet that under-reads range at a distance), and accurately when closer. The drone
tracks the pipeline's setpoints exactly (a kinematic vehicle), so the test is deterministic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.frames import gate_pose_body, rot_to_quat, rot_z
from app.core.pipeline import FixedSelector, Pipeline, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import PerceptionEstimate

GATE = np.array([10.0, 0.0, -2.0])
IMAGE = np.zeros((200, 200, 3), np.uint8)


class ScriptedPerception:
    def __init__(self, short_m: float, accurate_within_m: float = 3.0) -> None:
        self.short_m, self.accurate_within_m = short_m, accurate_within_m
        self.state: VehicleState | None = None

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        assert self.state is not None
        rot = rot_z(_yaw(self.state.quat_wxyz))
        r, theta, psi, phi = gate_pose_body(self.state.pos_ned_m, rot, GATE, 0.0)
        ahead = (GATE - self.state.pos_ned_m)[0] > 0.3 and abs(psi) < math.radians(45.0)
        if r > self.accurate_within_m:
            r -= self.short_m
        var = (0.01, 1e-4, 1e-4, 1e-4)
        return PerceptionEstimate((r, theta, psi, phi), 0.95 if ahead else 0.02, var, False)


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def fly(short_m: float, strategy: Strategy, perception: ScriptedPerception | None = None,
        prior_offset_m: tuple[float, float, float] = (0.3, 0.2, 0.0)) -> tuple[Pipeline, float | None, list[float]]:
    """Fly the one-gate course; returns the pipeline, the drone's north when the course was declared
    done (None if never), and the norths flown."""
    perception = perception or ScriptedPerception(short_m)
    pipe = Pipeline(perception, FixedSelector(strategy), [(GATE + np.array(prior_offset_m), 0.0)])  # type: ignore[arg-type]
    pos, vel, yaw = np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0
    norths: list[float] = []
    dt = 1.0 / 15.0
    for k in range(15 * 20):
        t = k * dt
        state = VehicleState(pos, vel, rot_to_quat(rot_z(yaw)), np.zeros(3))
        perception.state = state
        out = pipe.tick(t, IMAGE, state)
        if pipe.done:
            return pipe, float(pos[0]), norths
        sp = out.setpoint(t + dt)
        pos, vel, yaw = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy(), out.trajectory.yaw_rad
        norths.append(float(pos[0]))
    return pipe, None, norths


@pytest.mark.parametrize("strategy", [Strategy.MIN_JERK, Strategy.MIN_JERK_STOP, Strategy.MIN_ACC])
@pytest.mark.parametrize("short_m", [0.0, 1.0, 2.5])
def test_the_course_ends_beyond_the_real_last_gate(strategy: Strategy, short_m: float) -> None:
    pipe, done_at, norths = fly(short_m, strategy)
    assert done_at is not None, f"never done; flew to {max(norths):.2f} m"
    assert done_at > GATE[0], f"declared done at north {done_at:.2f} m, in front of the gate at {GATE[0]} m"


def test_a_short_estimate_is_caught_by_seeing_the_gate_ahead() -> None:
    # 2.5 m short: crossing the estimated plane and flying the confirming distance beyond it still leaves
    # the drone in front of the gate; the gate, seen ahead, sends the target back to it.
    pipe, done_at, _ = fly(2.5, Strategy.MIN_JERK)
    assert pipe.reverts >= 1 and done_at is not None and done_at > GATE[0]


class PhantomPerception(ScriptedPerception):
    """Sees the real gate accurately; once past it, 'sees' a gate 2.5 m ahead of the drone on every frame
    (DroNet's false positives on an empty view), which would lead a drone that believed each of them on for ever."""

    def step(self, image_rgb: object) -> PerceptionEstimate:
        assert self.state is not None
        if self.state.pos_ned_m[0] <= GATE[0] + 0.2:
            return super().step(image_rgb)
        return PerceptionEstimate((2.5, math.pi / 2, 0.0, 0.0), 0.95, (0.01, 1e-4, 1e-4, 1e-4), False)


def test_phantoms_beyond_the_last_gate_take_its_pass_back_once_at_most() -> None:
    pipe, done_at, norths = fly(0.0, Strategy.MIN_ACC, PhantomPerception(0.0), prior_offset_m=(0.0, 0.0, 0.0))
    assert done_at is not None, f"led on by phantoms to north {max(norths):.1f} m"
    assert pipe.reverts <= 1
    assert done_at < GATE[0] + 8.0, f"done only at north {done_at:.1f} m"
