"""A measurement whose variances sum past `max_var_sum` is not used: a disturbance that freezes DroNet's output
on one wrong pose does not drag the gate estimate to it, however many ticks it lasts.

A scripted perception stands in for DroNet + CovNet: the true pose with small variances, except for a
stretch of ticks where it reports the same wrong pose (the gate 3.5 m ahead, wherever the drone is) with
σ²_sum = 12. The drone tracks the setpoints exactly (a kinematic vehicle).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.frames import gate_pose_body, rot_to_quat, rot_z
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, TickReason, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import PerceptionEstimate

GATE = np.array([14.0, 0.0, -2.0])
IMAGE = np.zeros((200, 200, 3), np.uint8)
DT_S = 1.0 / 15.0
FROZEN_TICKS = range(3, 40)  # from the third tick on, 2.5 s of a frozen, wrong, very uncertain output
CLEAN_VAR = (0.5, 0.01, 0.01, 0.01)  # a noisy flight: CovNet is never very sure
FROZEN_VAR = (9.0, 1.0, 1.0, 1.0)  # σ²_sum 12


class FreezingPerception:
    def __init__(self) -> None:
        self.pos_ned_m = np.zeros(3)
        self.yaw_rad = 0.0
        self.k = 0

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        self.k += 1
        if self.k in FROZEN_TICKS:
            return PerceptionEstimate((3.5, math.pi / 2, 0.0, 0.0), 0.8, FROZEN_VAR, False)
        pose = gate_pose_body(self.pos_ned_m, rot_z(self.yaw_rad), GATE, 0.0)
        return PerceptionEstimate(pose, 0.95, CLEAN_VAR, False)


def fly(max_var_sum: float) -> tuple[float, list[TickReason]]:
    """Fly toward the gate through the frozen stretch; the worst error of the gate estimate along north while
    it was frozen, and each frozen tick's reason."""
    perception = FreezingPerception()
    pipe = Pipeline(perception, FixedSelector(Strategy.MIN_VEL), [(GATE, 0.0)],  # type: ignore[arg-type]
                    PipelineConfig(max_var_sum=max_var_sum))
    pos, vel, yaw = np.array([0.0, 0.0, -2.0]), np.zeros(3), 0.0
    worst, reasons = 0.0, []
    for k in range(1, FROZEN_TICKS.stop + 1):
        t = k * DT_S
        perception.pos_ned_m, perception.yaw_rad = pos, yaw
        out = pipe.tick(t, IMAGE, VehicleState(pos, vel, rot_to_quat(rot_z(yaw)), np.zeros(3)))
        if k in FROZEN_TICKS:
            worst = max(worst, abs(float(out.gate_pos_ned_m[0] - GATE[0])))
            reasons.append(out.reason)
        sp = out.setpoint(t + DT_S)
        pos, vel, yaw = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy(), out.trajectory.yaw_rad
    return worst, reasons


def test_a_frozen_hopeless_output_drags_the_estimate_when_used() -> None:
    worst, _ = fly(max_var_sum=1e9)
    assert worst > 1.0, f"the frozen pose moved the estimate only {worst:.2f} m: this test shows nothing"


@pytest.mark.parametrize("max_var_sum", [2.0, 8.0])
def test_a_frozen_hopeless_output_is_not_used(max_var_sum: float) -> None:
    worst, reasons = fly(max_var_sum)
    assert worst < 0.2, f"the estimate moved {worst:.2f} m toward a pose CovNet called hopeless"
    # not seen: the last estimate flown on, then a search (brake and hover)
    assert TickReason.TRACK not in reasons and reasons[0] is TickReason.COAST and reasons[-1] is TickReason.SEARCH
