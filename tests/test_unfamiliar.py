"""An unfamiliar scene flies safe: frames with a high unfamiliarity hold the drone and leave the gate estimate alone.

A scripted perception stands in for the networks (the subject is the pipeline's rule): it reports the real
gate, except on the frames it marks unfamiliar, where it reports a gate 4 m to the side, confidently, and a
high ν_all. The drone tracks the setpoints exactly, so the test is deterministic.
"""

from __future__ import annotations

import numpy as np

from app.core.frames import gate_pose_body, rot_to_quat
from app.core.pipeline import FixedSelector, Pipeline, PipelineConfig, TickReason, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import PerceptionEstimate

GATE = np.array([14.0, 0.0, -2.0])
IMAGE = np.zeros((200, 200, 3), np.uint8)
VAR = (0.01, 1e-4, 1e-4, 1e-4)


class Scripted:
    def __init__(self, unfamiliar_ticks: range, disturbed_only: bool = False) -> None:
        self.unfamiliar_ticks, self.k = unfamiliar_ticks, -1
        self.disturbed_only = disturbed_only  # ν high (unlike clean frames), ν_all low (like trained ones)
        self.state: VehicleState | None = None

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        assert self.state is not None
        self.k += 1
        odd = self.k in self.unfamiliar_ticks
        gate = GATE + (np.array([0.0, 4.0, 0.0]) if odd else 0.0)
        pose = gate_pose_body(self.state.pos_ned_m, np.eye(3), gate, 0.0)
        return PerceptionEstimate(pose, 0.99, VAR, False, novelty=9.0 if odd else 0.5,
                                  unfamiliarity=(0.8 if self.disturbed_only else 9.0) if odd else 0.3)


def _fly(unfamiliar: range, config: PipelineConfig | None = None,
         disturbed_only: bool = False) -> tuple[list[TickReason], list[float]]:
    config = config or PipelineConfig()
    perception = Scripted(unfamiliar, disturbed_only)
    pipe = Pipeline(perception, FixedSelector(Strategy.MIN_JERK), [(GATE, 0.0)], config)  # type: ignore[arg-type]
    pos, vel = np.array([0.0, 0.0, -2.0]), np.zeros(3)
    reasons, gate_east = [], []
    dt = 1.0 / 15.0
    for k in range(40):
        state = VehicleState(pos, vel, rot_to_quat(np.eye(3)), np.zeros(3))
        perception.state = state
        out = pipe.tick(k * dt, IMAGE, state)
        reasons.append(out.reason)
        gate_east.append(float(out.gate_pos_ned_m[1]))
        sp = out.setpoint((k + 1) * dt)
        pos, vel = sp.pos_ned_m.copy(), sp.vel_ned_m_s.copy()
        if out.reason is TickReason.UNFAMILIAR:
            assert out.strategy is Strategy.SAFE and out.chosen is None
    return reasons, gate_east


def test_unfamiliar_frames_hold_and_their_poses_are_not_used() -> None:
    reasons, gate_east = _fly(range(10, 20))
    assert reasons[10:20] == [TickReason.UNFAMILIAR] * 10
    assert TickReason.TRACK in reasons[20:25]  # familiar again: flies on
    assert max(abs(e) for e in gate_east) < 0.2  # the 4 m-off poses never moved the estimate


def test_the_rule_follows_its_threshold() -> None:
    reasons, gate_east = _fly(range(10, 20), PipelineConfig(unfamiliar_nu=10.0))
    assert TickReason.UNFAMILIAR not in reasons
    assert max(abs(e) for e in gate_east) > 1.0  # without the rule the wrong poses pull the estimate away


def test_a_frame_unlike_clean_ones_but_like_the_trained_disturbances_does_not_hold() -> None:
    """ν (fitted to clean frames) is high on a disturbed frame; the hold reads ν_all, fitted to every
    training frame, which a trained disturbance leaves low."""
    reasons, _ = _fly(range(10, 20), disturbed_only=True)
    assert TickReason.UNFAMILIAR not in reasons
