"""Mapping a real camera's frames to the network's camera: undistortion, mount tilt, resampling."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.frames import body_to_camera_rot
from firmware_interface.camera_geometry import (
    VIRTUAL_CAMERA,
    CameraGeometry,
    CameraModel,
    FrameMapper,
    FramePreparer,
)


def _project(cam: CameraModel, p_body: np.ndarray) -> np.ndarray:
    """Pixel (u, v) of body-frame points seen by `cam` (OpenCV's model, distortion included)."""
    p_cam = p_body @ body_to_camera_rot(cam.tilt_up_rad).T
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.k_matrix,
                              np.asarray(cam.dist, np.float64))
    return uv.reshape(-1, 2)


def _dot_image(cam: CameraModel, uv: np.ndarray) -> np.ndarray:
    img = np.zeros((cam.height_px, cam.width_px, 3), np.uint8)
    cv2.circle(img, (round(uv[0] * 16), round(uv[1] * 16)), 3 * 16 * cam.width_px // 200, (255, 255, 255), -1,
               lineType=cv2.LINE_AA, shift=4)
    return img


def _centroid(img: np.ndarray) -> np.ndarray:
    w = img[:, :, 0].astype(np.float64)
    ys, xs = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


# A 640×480 camera, 60° across, barrel distortion, tilted up 15°: a typical racing-drone mount.
NATIVE = CameraModel(640, 480, 554.0, 556.0, 322.5, 236.0, (-0.12, 0.03, 0.001, -0.0008, 0.0),
                     math.radians(15.0))


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (1.0, 0.2, -0.3), (1.0, -0.35, -0.1), (1.0, 0.3, 0.05)])
def test_a_point_lands_where_the_network_camera_would_see_it(direction: tuple[float, float, float]) -> None:
    """A dot drawn where the distorted, tilted camera sees a point is found, after mapping, where the
    untilted ideal 200×200 camera sees the same point (within half a virtual pixel)."""
    p = np.array([direction]) * 5.0
    native_uv = _project(NATIVE, p)[0]
    assert 0 <= native_uv[0] < NATIVE.width_px and 0 <= native_uv[1] < NATIVE.height_px
    mapped = FrameMapper(NATIVE)(_dot_image(NATIVE, native_uv))
    expected = _project(VIRTUAL_CAMERA, p)[0]
    assert mapped.shape == (200, 200, 3)
    assert np.linalg.norm(_centroid(mapped) - expected) < 0.5


def test_the_network_camera_is_passed_through_untouched() -> None:
    img = np.random.default_rng(0).integers(0, 256, (200, 200, 3), dtype=np.uint8)
    m = FrameMapper(CameraModel.pinhole(200, 200, math.radians(90.0)))
    assert m.identity and m(img) is img
    assert not FrameMapper(CameraModel.pinhole(200, 200, math.radians(90.0), math.radians(5.0))).identity


@settings(max_examples=40, deadline=None)
@given(st.floats(0.25, 4.0), st.floats(-0.6, 0.6), st.floats(-0.4, 0.4))
def test_a_scaled_camera_sees_the_same_rays(scale: float, x: float, y: float) -> None:
    """The same sensor at another resolution: (u' + 0.5) = s · (u + 0.5) for every ray."""
    cam = CameraModel(640, 480, 554.0, 556.0, 322.5, 236.0)
    small = cam.scaled(round(640 * scale), round(480 * scale))
    p = np.array([[1.0, x, y]])
    sx, sy = small.width_px / 640, small.height_px / 480
    uv, uv_s = _project(cam, p)[0], _project(small, p)[0]
    np.testing.assert_allclose(uv_s + 0.5, (uv + 0.5) * np.array([sx, sy]), atol=1e-6)


def test_any_size_grey_or_colour_becomes_the_network_frame() -> None:
    prep = FramePreparer(CameraGeometry(math.radians(90.0)))
    for shape in ((480, 640), (480, 640, 3), (480, 640, 4), (200, 200, 3), (97, 211)):
        out = prep(np.full(shape, 120, np.uint8))
        assert out.shape == (200, 200, 3) and out.dtype == np.uint8
    assert len(prep._mappers) == 3  # one map per input size, built once


def test_a_calibration_scales_to_the_frames_size() -> None:
    geo = CameraGeometry(calibration=NATIVE, tilt_up_rad=NATIVE.tilt_up_rad)
    assert geo.model_for(640, 480) == NATIVE
    half = geo.model_for(320, 240)
    assert half.fx_px == pytest.approx(277.0) and half.cx_px == pytest.approx((322.5 + 0.5) / 2 - 0.5)


@pytest.mark.parametrize("bad", [dict(fx_px=0.0), dict(dist=(0.1, 0.2)), dict(width_px=4),
                                 dict(tilt_up_rad=2.0), dict(cx_px=math.nan)])
def test_bad_camera_models_are_refused(bad: dict[str, object]) -> None:
    args = dict(width_px=640, height_px=480, fx_px=554.0, fy_px=556.0, cx_px=320.0, cy_px=240.0)
    args.update(bad)
    with pytest.raises(ValueError, match="camera model"):
        CameraModel(**args)  # type: ignore[arg-type]


@pytest.mark.slow
def test_a_tilted_narrow_camera_gives_the_native_pose_after_mapping() -> None:
    """The same gates rendered by the native camera and by a 640×480, 60°, 15°-up camera whose frames are
    mapped: DroNet's pose errors stay of the native error's order (the part of the view the narrow camera
    does not see is filled from its edge, which DroNet never saw in training: up to 3× the native error),
    while resizing without the geometry is an order of magnitude worse."""
    from sim_bridge.bench.camera_mapping import measure

    r = measure(24)
    native, mapped, resized = r["native"], r["mapped"], r["resized"]
    assert np.all(mapped[:3] <= 3.0 * native[:3])  # r, θ, ψ (φ, the gate's roll, is DroNet's weakest)
    assert mapped[0] < 0.35 and resized[0] > 5.0 * mapped[0] and resized[1] > 5.0 * mapped[1]


def test_the_camera_maps_every_frame_it_hands_over(tmp_path: object) -> None:
    """A 640×480 video read by the flight's camera with a tilted calibrated lens: each frame handed over
    is the mapping of the decoded frame (the one function, not a resize)."""
    from pathlib import Path

    from firmware_interface.camera import CameraSourceConfig, open_camera

    path = Path(str(tmp_path)) / "tilted.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (640, 480))
    assert writer.isOpened()
    rng = np.random.default_rng(0)
    for _ in range(5):
        writer.write(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
    writer.release()
    cap = cv2.VideoCapture(str(path))
    decoded = []
    while (got := cap.read())[0]:
        decoded.append(got[1])
    cap.release()
    geometry = CameraGeometry(calibration=NATIVE, tilt_up_rad=NATIVE.tilt_up_rad)
    cam = open_camera(CameraSourceConfig(str(path), realtime=False, geometry=geometry))
    try:
        frames = []
        while (f := cam.wait_latest(2.0)) is not None:
            frames.append(f)
    finally:
        cam.close()
    prepare = FramePreparer(geometry)
    assert len(frames) == len(decoded) == 5
    for f, raw in zip(frames, decoded, strict=True):
        assert f.native_hw == (480, 640)
        np.testing.assert_array_equal(f.image_rgb, prepare(raw))
