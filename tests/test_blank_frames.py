"""A blank frame (washed out to white, black or one flat grey) shows no gate, whatever DroNet says of it.

DroNet answers a blank frame with one fixed pose, about 3.5 m straight ahead, and P(gate) near 0.8; fused,
that estimate travels with the drone and a pass is counted where there is no gate. The block contrast
(`block_contrast`) tells such a frame from any rendered scene, and the pipeline then flies as it does with
no gate in view.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.frames import euler_to_rot, rot_to_quat, rot_z
from app.core.pipeline import FixedSelector, Pipeline, TickReason, VehicleState
from app.core.planners import Strategy
from models.runtime.perception import BLANK_CONTRAST, SEQ_LEN, PerceptionEstimate, block_contrast, load_perception
from sim_bridge.world.disturbances import Levels, apply_disturbances
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.tracks import Gate, StartPose, Track

CAM = CameraConfig()
GATE_NED_M = np.array([6.0, 0.0, -2.0])
TRACK = Track("one", (Gate(tuple(GATE_NED_M), 0.0),), StartPose((0.0, 0.0, -2.0), 0.0))
# The `heavy` preset's maxima of exposure, brightness, contrast and saturation: every pixel clipped at 255 (a gate
# or a dark ground still shows through fewer of them, its colour under the clip; then the frame is not blank).
WASHED_OUT = Levels(brightness=6.0, contrast=6.0, saturation=0.05, exposure=3.5, noise=0.6)
CLEAN = Levels()
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)


def rendered(seed: int, family: str, levels: Levels = CLEAN) -> np.ndarray:
    """The gate 6 m ahead, drawn in `family`, with `levels` of disturbance."""
    out = Renderer(TRACK, CAM, seed, family=family).render(np.array([0.0, 0.0, -2.0]), euler_to_rot(0, 0, 0), 0)
    return apply_disturbances(out.image_rgb, levels, np.zeros(3), np.zeros(3), CAM, np.random.default_rng(seed))


@given(st.integers(0, 255), st.floats(0.0, 1.0))
@SETTINGS
def test_a_flat_frame_is_blank_through_the_sensor_noise(grey: int, noise: float) -> None:
    """One grey level everywhere plus sensor noise up to σ = 6 grey levels (the `heavy` preset's baseline is
    3.6): the 8×8 block means average it away. (Noise episodes several times stronger are not called blank:
    the rule errs toward using a frame.)"""
    img = np.full((200, 200, 3), grey, np.uint8)
    img = apply_disturbances(img, Levels(noise=noise), np.zeros(3), np.zeros(3), CAM, np.random.default_rng(grey))
    assert block_contrast(img) < BLANK_CONTRAST


@given(st.integers(0, 40), st.integers(-60, 60), st.floats(0.25, 1.0))
@SETTINGS
def test_block_contrast_ignores_an_offset_and_scales_with_contrast(seed: int, offset: int, gain: float) -> None:
    """std(a + b·x) = |b|·std(x): a brightness offset leaves it alone, a contrast gain scales it (away from
    clipping, and to within the rounding of the scaled frame to whole grey levels)."""
    rng = np.random.default_rng(seed)
    x = rng.integers(70, 186, (25, 25, 3)).repeat(8, 0).repeat(8, 1).astype(np.float64)
    base = block_contrast(x.astype(np.uint8))
    assert block_contrast(np.clip(x + offset, 0, 255).astype(np.uint8)) == pytest.approx(base, abs=1e-3)
    scaled = np.round(128 + gain * (x - 128)).astype(np.uint8)
    assert block_contrast(scaled) == pytest.approx(gain * base, abs=0.3)


@pytest.mark.parametrize("family", ["classic", "backdrop", "clutter", "dim", "shapes"])
def test_every_style_family_shows_something_and_a_washed_out_frame_does_not(family: str) -> None:
    clean = rendered(3, family)
    assert block_contrast(clean) > 3 * BLANK_CONTRAST
    washed = rendered(3, family, WASHED_OUT)
    assert block_contrast(washed) < BLANK_CONTRAST


def test_the_shipped_perception_calls_a_washed_out_frame_blank_and_no_gate() -> None:
    perception = load_perception("onnx")
    washed = rendered(3, "classic", WASHED_OUT)
    for _ in range(SEQ_LEN):
        est = perception.step(washed)
    assert est.contrast is not None and est.blank and not est.gate_visible
    assert est.var is not None  # its prediction still went into CovNet's buffer
    seen = perception.step(rendered(3, "classic"))
    assert not seen.blank and seen.gate_visible


class WashedOut:
    """DroNet's answer to a blank frame, as the shipped networks give it: the gate 3.5 m straight ahead,
    P(gate) 0.83, modest variances; a flight that used it would fly into an estimate moving with it."""

    def reset(self) -> None:
        pass

    def step(self, image_rgb: object) -> PerceptionEstimate:
        return PerceptionEstimate((3.55, 1.62, 0.0, 0.0), 0.83, (0.5, 0.01, 0.01, 0.01), False, contrast=0.2)


def test_the_pipeline_never_fuses_a_blank_frame() -> None:
    prior = GATE_NED_M + np.array([0.0, 3.0, 0.0])  # the course file's position, 3 m off the gate
    pipe = Pipeline(WashedOut(), FixedSelector(Strategy.MIN_JERK), [(prior, 0.0)])  # type: ignore[arg-type]
    pos, vel = np.array([0.0, 0.0, -2.0]), np.zeros(3)
    reasons = set()
    for k in range(1, 60):  # 4 s of blank frames, the drone following its setpoints
        out = pipe.tick(k / 15.0, np.zeros((200, 200, 3), np.uint8),
                        VehicleState(pos, vel, rot_to_quat(rot_z(0.0)), np.zeros(3)))
        sp = out.setpoint((k + 1) / 15.0)
        pos, vel = sp.pos_ned_m, sp.vel_ned_m_s
        reasons.add(out.reason)
        np.testing.assert_allclose(out.gate_pos_ned_m, prior, atol=1e-9)  # the estimate stays the prior
    assert reasons == {TickReason.SEARCH}
    assert pipe.target == 0 and math.dist(pos, GATE_NED_M) > 2.5  # no pass counted, the gate not reached
