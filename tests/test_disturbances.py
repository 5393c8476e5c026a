"""Disturbance levels → pixels, schedules and presets: documented effects on image statistics."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.frames import euler_to_rot
from sim_bridge.world.disturbances import (
    BASE_EXPOSURE_S,
    PRESETS,
    DisturbanceSchedule,
    Episode,
    Levels,
    apply_disturbances,
    blur_vector_px,
    draw_schedule,
    motion_blur_kernel,
)
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.tracks import paper_track

CAM = CameraConfig()
ZERO = np.zeros(3)


@pytest.fixture(scope="module")
def frame() -> np.ndarray:
    out = Renderer(paper_track(), CAM, seed=2, distractors=6).render(
        np.array([1.0, 0.0, -2.0]), euler_to_rot(0.1, -0.05, 0.1), 0, with_visibility=False)
    return out.image_rgb


def disturb(img: np.ndarray, levels: Levels, omega: np.ndarray = ZERO, vel: np.ndarray = ZERO,
            seed: int = 0) -> np.ndarray:
    return apply_disturbances(img, levels, omega, vel, CAM, np.random.default_rng(seed))


def mean(img: np.ndarray) -> float:
    return float(img.mean())


def std(img: np.ndarray) -> float:
    return float(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).std())


def saturation(img: np.ndarray) -> float:
    return float(cv2.cvtColor(img, cv2.COLOR_RGB2HSV)[..., 1].mean())


def hf_energy(img: np.ndarray) -> float:
    return float(cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var())


# ------------------------------------------------------------------------ levels → pixels


def test_levels_validation() -> None:
    with pytest.raises(ValueError):
        Levels(brightness=-0.1)
    with pytest.raises(ValueError):
        Levels(noise=math.nan)
    assert Levels(exposure=-2.0).exposure == -2.0
    assert Levels().is_clean and not Levels(blur=1.0).is_clean


def test_clean_levels_at_rest_leave_frame_unchanged(frame: np.ndarray) -> None:
    out = disturb(frame, Levels())
    assert np.array_equal(out, frame) and out is not frame
    # The blur level only lengthens the exposure: without motion nothing smears.
    assert np.array_equal(disturb(frame, Levels(blur=5.0)), frame)


def test_brightness_raises_mean(frame: np.ndarray) -> None:
    assert mean(disturb(frame, Levels(brightness=1.0))) == pytest.approx(min(255.0, mean(frame) + 30.0), abs=4.0)
    assert mean(disturb(frame, Levels(brightness=3.0))) > mean(disturb(frame, Levels(brightness=1.0))) + 20.0


@pytest.mark.parametrize("c", [0.5, 1.0, 3.811])
def test_contrast_lowers_std_keeps_mean(frame: np.ndarray, c: float) -> None:
    out = disturb(frame, Levels(contrast=c))
    assert std(out) == pytest.approx(std(frame) / (1.0 + c), rel=0.05, abs=0.6)
    assert mean(out) == pytest.approx(mean(frame), abs=2.0)


def test_saturation_desaturates(frame: np.ndarray) -> None:
    s0 = saturation(frame)
    assert saturation(disturb(frame, Levels(saturation=0.0125))) == pytest.approx(0.75 * s0, rel=0.1)
    assert saturation(disturb(frame, Levels(saturation=0.05))) < 2.0  # fully grey
    assert mean(disturb(frame, Levels(saturation=0.05))) == pytest.approx(mean(frame), abs=3.0)


def test_exposure_gain(frame: np.ndarray) -> None:
    under = disturb(frame, Levels(exposure=-2.0))
    over = disturb(frame, Levels(exposure=2.0))
    assert mean(under) == pytest.approx(mean(frame) / 2.0, abs=1.0)
    assert mean(frame) < mean(over) <= 2.0 * mean(frame)
    assert (over == 255).mean() > (frame == 255).mean()  # highlights clip


def test_noise_raises_high_frequency_energy_by_sigma_squared(frame: np.ndarray) -> None:
    out = disturb(frame, Levels(noise=2.0))  # σ = 12
    diff = out.astype(float) - frame.astype(float)
    assert diff.std() == pytest.approx(12.0, rel=0.1)
    assert abs(diff.mean()) < 1.0
    assert hf_energy(out) > hf_energy(frame) + 100.0


def test_noise_deterministic_given_rng(frame: np.ndarray) -> None:
    lv = Levels(noise=1.0)
    assert np.array_equal(disturb(frame, lv, seed=3), disturb(frame, lv, seed=3))
    assert not np.array_equal(disturb(frame, lv, seed=3), disturb(frame, lv, seed=4))
    # The rng advances by the same amount whatever the levels (paired flights stay in step).
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    apply_disturbances(frame, Levels(), ZERO, ZERO, CAM, r1)
    apply_disturbances(frame, Levels(noise=3.0, contrast=1.0), np.ones(3), np.ones(3), CAM, r2)
    assert r1.integers(1 << 30) == r2.integers(1 << 30)


def test_input_not_modified(frame: np.ndarray) -> None:
    before = frame.copy()
    disturb(frame, Levels(brightness=2, contrast=2, saturation=0.02, exposure=1, blur=2, noise=2), np.ones(3))
    assert np.array_equal(before, frame)


# ------------------------------------------------------------------------ motion blur


def test_blur_direction_from_rates() -> None:
    fx = CAM.intrinsics[0]
    du, dv = blur_vector_px(np.array([0.0, 0.0, 2.0]), ZERO, CAM, 0.0)  # yaw right → scene moves left
    assert du == pytest.approx(-fx * 2.0 * BASE_EXPOSURE_S) and dv == pytest.approx(0.0)
    du, dv = blur_vector_px(np.array([0.0, 1.0, 0.0]), ZERO, CAM, 3.0)  # pitch up → scene moves down
    assert du == pytest.approx(0.0, abs=1e-12) and dv == pytest.approx(fx * 4.0 * BASE_EXPOSURE_S)
    du, dv = blur_vector_px(ZERO, np.array([0.0, 5.0, 0.0]), CAM, 0.0)  # sideways flight
    assert du == pytest.approx(-fx * 5.0 / 5.0 * BASE_EXPOSURE_S)


@given(du=st.floats(-15, 15), dv=st.floats(-15, 15))
@settings(max_examples=60, deadline=None, derandomize=True)
def test_kernel_is_a_centred_line_of_the_right_length(du: float, dv: float) -> None:
    length = math.hypot(du, dv)
    k = motion_blur_kernel(du, dv).astype(float)
    assert k.sum() == pytest.approx(1.0, abs=1e-5) and k.shape[0] % 2 == 1 and k.shape[1] % 2 == 1
    ys, xs = np.mgrid[0:k.shape[0], 0:k.shape[1]]
    xs, ys = xs - k.shape[1] // 2, ys - k.shape[0] // 2
    assert abs((k * xs).sum()) < 1e-4 and abs((k * ys).sum()) < 1e-4
    if length >= 3.0:
        d = np.array([du, dv]) / length
        along = (k * (xs * d[0] + ys * d[1]) ** 2).sum()
        across = (k * (-xs * d[1] + ys * d[0]) ** 2).sum()
        assert math.sqrt(12.0 * along) == pytest.approx(length, abs=0.6)  # uniform segment: var = L²/12
        assert across < 0.3


def grad_ratios(before: np.ndarray, after: np.ndarray) -> tuple[float, float]:
    """How much the mean |horizontal| and |vertical| pixel differences shrank."""
    g0, g1 = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(float) for x in (before, after))
    return (float(np.abs(np.diff(g1, axis=1)).mean() / np.abs(np.diff(g0, axis=1)).mean()),
            float(np.abs(np.diff(g1, axis=0)).mean() / np.abs(np.diff(g0, axis=0)).mean()))


def test_rate_blur_smears_along_the_flow(frame: np.ndarray) -> None:
    yaw = disturb(frame, Levels(blur=3.0), omega=np.array([0.0, 0.0, 2.0]))  # ≈ 6.4 px horizontal
    pitch = disturb(frame, Levels(blur=3.0), omega=np.array([0.0, 2.0, 0.0]))  # ≈ 6.4 px vertical
    rx, ry = grad_ratios(frame, yaw)
    assert rx < 0.8 * ry
    rx, ry = grad_ratios(frame, pitch)
    assert ry < 0.8 * rx
    assert hf_energy(yaw) < 0.5 * hf_energy(frame)
    # Physical blur at the base exposure (blur level 0) is weaker but present.
    base = disturb(frame, Levels(), omega=np.array([0.0, 0.0, 2.0]))
    assert hf_energy(yaw) < hf_energy(base) < hf_energy(frame)


# ------------------------------------------------------------------------ schedules


def test_unknown_preset_lists_valid_ones() -> None:
    with pytest.raises(ValueError) as exc:
        draw_schedule("bogus", 0, 10.0)
    msg = str(exc.value)
    assert "\n" not in msg and "bogus" in msg and all(p in msg for p in PRESETS)


def test_envelope_ramps_and_overlap_takes_max() -> None:
    a = Episode(1.0, 2.0, Levels(brightness=2.0, exposure=-1.0))
    b = Episode(2.0, 2.0, Levels(brightness=1.0, contrast=3.0, exposure=1.5))
    sched = DisturbanceSchedule((a, b), baseline_noise=0.3)
    assert sched.levels_at(0.5) == Levels(noise=0.3)
    assert sched.levels_at(1.1).brightness == pytest.approx(1.0)  # halfway up the 0.2 s ramp
    assert sched.levels_at(1.5).brightness == pytest.approx(2.0)
    mid = sched.levels_at(2.5)
    assert (mid.brightness, mid.contrast, mid.exposure) == pytest.approx((2.0, 3.0, 1.5))
    assert sched.levels_at(2.9).exposure == pytest.approx(1.5)
    assert sched.levels_at(3.95).contrast == pytest.approx(0.75)
    assert not sched.active_at(4.5) and sched.active_at(2.0)


@given(seed=st.integers(0, 10**6), preset=st.sampled_from(["paper", "heavy"]))
@settings(max_examples=30, deadline=None, derandomize=True)
def test_preset_episodes_in_range(seed: int, preset: str) -> None:
    sched = draw_schedule(preset, seed, 60.0)
    assert sched == draw_schedule(preset, seed, 60.0)
    assert sched.preset == preset and len(sched.episodes) >= 1
    on = np.array([e.onset_s for e in sched.episodes])
    dur = np.array([e.duration_s for e in sched.episodes])
    gap, d_rng, top = ((4.0, 10.0), (1.0, 3.0), 4.0) if preset == "paper" else ((2.0, 5.0), (2.0, 5.0), 6.0)
    assert np.all(np.diff(on) >= gap[0]) and np.all(np.diff(on) <= gap[1]) and on[-1] < 60.0
    assert np.all((dur >= d_rng[0]) & (dur <= d_rng[1]))
    for e in sched.episodes:
        lv = e.levels
        assert not lv.is_clean
        assert lv.brightness <= top and lv.contrast <= top and lv.saturation <= (0.04 if preset == "paper" else 0.05)
        assert abs(lv.exposure) <= (2.5 if preset == "paper" else 3.5)


def test_none_preset_is_clean() -> None:
    sched = draw_schedule("none", 5, 100.0)
    assert not sched.episodes and all(sched.levels_at(t).is_clean for t in np.arange(0.0, 100.0, 0.5))


def test_presets_move_statistics_as_documented(frame: np.ndarray) -> None:
    """Sample a minute of each preset on one clean frame at rest."""
    m0, s0, sat0, hf0 = mean(frame), std(frame), saturation(frame), hf_energy(frame)
    times = np.arange(0.0, 60.0, 0.25)
    moved: dict[str, float] = {}
    for preset in PRESETS:
        sched = draw_schedule(preset, 7, 60.0)
        rng = np.random.default_rng(0)
        dev = []
        for t in times:
            lv = sched.levels_at(float(t))
            out = apply_disturbances(frame, lv, ZERO, ZERO, CAM, rng)
            if preset == "none":
                assert np.array_equal(out, frame)
                continue
            m, s, sat, hf = mean(out), std(out), saturation(out), hf_energy(out)
            dev.append(abs(m - m0) + abs(s - s0) + abs(sat - sat0))
            if not sched.active_at(float(t)):  # baseline sensor noise only
                assert hf > hf0 and abs(m - m0) < 1.0
            if lv.brightness > 0.5 and lv.exposure == 0.0:
                assert m > m0 + 5.0
            if lv.contrast > 0.5 and lv.exposure == 0.0 and lv.brightness == 0.0:
                assert s < s0 / (1.0 + 0.8 * lv.contrast) + 6.0 * lv.noise
            if lv.saturation > 0.01 and lv.exposure == 0.0:
                assert sat < sat0 * (1.0 - 0.7 * min(1.0, 20.0 * lv.saturation)) + 3.0
            if lv.noise > 1.0 and lv.contrast == 0.0 and lv.exposure == 0.0:
                assert hf > hf0 + 30.0 * lv.noise**2
            if lv.exposure < -0.5 and lv.brightness == 0.0:
                assert m < m0
        if dev:
            moved[preset] = float(np.mean(dev))
    assert 0.0 < moved["paper"] < moved["heavy"]
