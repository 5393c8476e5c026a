"""Renderer geometry against independent oracles (ray casting, analytic projection), style determinism."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from app.core.frames import FloatArray, euler_to_rot, gate_world_from_pose
from sim_bridge.world.render import CameraConfig, Renderer, SceneStyle
from sim_bridge.world.tracks import GATE_BAR_M, GATE_OPENING_M, Gate, StartPose, Track, paper_track

CAM = CameraConfig()
GATE = Gate((5.0, 0.0, -2.0), 0.0)
ONE_GATE = Track("one", (GATE,), StartPose((0.0, 0.0, 0.0), 0.0))
FAR_GATE = Track("far", (Gate((500.0, 0.0, -2.0), 0.0),), StartPose((0.0, 0.0, 0.0), 0.0))
PLAIN = SceneStyle.plain()
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def red_mask(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 150) & (g < 80) & (b < 80)


def ground_mask(img: np.ndarray) -> np.ndarray:
    return np.all(img == np.array(PLAIN.ground_rgb_a, np.uint8), axis=-1)


def pixel_rays_ned(renderer: Renderer, rot_b2n: FloatArray, u: np.ndarray | None = None,
                   v: np.ndarray | None = None) -> np.ndarray:
    """Unnormalised rays (camera z = 1) in NED through pixel coordinates (u, v), default every pixel centre.

    An oracle independent of the renderer's drawing code (only the intrinsics and R_w2c are shared).
    """
    fx, fy, cx, cy = renderer.camera.intrinsics
    if u is None or v is None:
        u, v = np.meshgrid(np.arange(renderer.camera.width_px, dtype=float),
                           np.arange(renderer.camera.height_px, dtype=float))
    rays_c = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, dtype=float)], axis=-1)
    return rays_c @ renderer.world_to_camera(rot_b2n)  # row vectors: R_c2n r = r R_w2c


def raycast_bars(track: Track, pos: FloatArray, rays_ned: np.ndarray) -> np.ndarray:
    """Rays that hit a gate bar in front of the camera (slab test per box)."""
    h, o = GATE_BAR_M / 2, GATE_OPENING_M / 2
    bars = (((0, 0, -(o + h)), (h, o + 2 * h, h)), ((0, 0, o + h), (h, o + 2 * h, h)),
            ((0, -(o + h), 0), (h, h, o)), ((0, o + h, 0), (h, h, o)))
    hit = np.zeros(rays_ned.shape[:-1], bool)
    for gate in track.gates:
        for c_g, half in bars:
            centre = gate.pos + gate.rot_g2n @ np.array(c_g, float)
            org = gate.rot_g2n.T @ (pos - centre)
            d = rays_ned @ gate.rot_g2n  # ray directions in the box frame
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (-np.array(half) - org) / d, (np.array(half) - org) / d
            t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit |= (t_near <= t_far) & (t_far > 0) & (t_near > 0)
    return hit


def boundary_band(mask: np.ndarray) -> np.ndarray:
    """Pixels within one pixel (8-neighbourhood) of the mask's edge."""
    k = np.ones((3, 3), np.uint8)
    m = mask.astype(np.uint8)
    return cv2.dilate(m, k) != cv2.erode(m, k)


_ANG = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
_OFFSETS = np.concatenate([[[0.0, 0.0]], np.stack([np.cos(_ANG), np.sin(_ANG)], 1),
                           0.5 * np.stack([np.cos(_ANG), np.sin(_ANG)], 1)])


def assert_edges_within_1px(rendered: np.ndarray, oracle_at: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> None:
    """rendered (bool image) equals the oracle at pixel centres, except pixels within 1 px of the true edge.

    `oracle_at(u, v)` evaluates the exact predicate at arbitrary sub-pixel coordinates.
    """
    h, w = rendered.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    centre = oracle_at(uu, vv)
    bad_v, bad_u = np.nonzero(rendered != centre)
    if len(bad_u) == 0:
        return
    su = bad_u[:, None] + _OFFSETS[None, :, 0]
    sv = bad_v[:, None] + _OFFSETS[None, :, 1]
    samples = oracle_at(su, sv)  # (K, S)
    want = rendered[bad_v, bad_u]
    ok = np.where(want, samples.any(axis=1), (~samples).any(axis=1))
    assert ok.all(), f"{int((~ok).sum())} pixels off by > 1 px, e.g. (v, u) {np.c_[bad_v, bad_u][~ok][:5].tolist()}"


def assert_bars_match(renderer: Renderer, track: Track, pos: FloatArray, rot: FloatArray, img: np.ndarray) -> None:
    assert_edges_within_1px(red_mask(img), lambda u, v: raycast_bars(track, pos, pixel_rays_ned(renderer, rot, u, v)))


# ------------------------------------------------------------------------ camera


def test_intrinsics_square_pixels_and_centre() -> None:
    fx, fy, cx, cy = CameraConfig(640, 480).intrinsics
    assert fx == fy == pytest.approx(320.0)
    assert (cx, cy) == (319.5, 239.5)
    with pytest.raises(ValueError):
        CameraConfig(near_m=0.0)


def test_high_resolution_renders() -> None:
    cam = CameraConfig(640, 480, tilt_up_rad=math.radians(10))
    out = Renderer(paper_track(), cam, seed=3, distractors=5).render(np.array([0.0, 0.0, -2.0]), np.eye(3), 0)
    assert out.image_rgb.shape == (480, 640, 3) and out.image_rgb.dtype == np.uint8
    assert out.labels is not None and out.labels.shape == (480, 640)


# ------------------------------------------------------------------------ gate geometry


def opening_centroid(img: np.ndarray) -> tuple[float, float]:
    """Centroid of the non-red region enclosed by the red frame (the component not touching the border)."""
    free = (~red_mask(img)).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(free, connectivity=4)
    h, w = free.shape
    inner = [i for i in range(1, n) if stats[i, 0] > 0 and stats[i, 1] > 0
             and stats[i, 0] + stats[i, 2] < w and stats[i, 1] + stats[i, 3] < h]
    assert inner, "no enclosed opening found"
    best = max(inner, key=lambda i: stats[i, cv2.CC_STAT_AREA])
    return float(cents[best, 0]), float(cents[best, 1])


@SETTINGS
@given(dist=st.floats(4.0, 9.0), lat=st.floats(-1.2, 1.2), vert=st.floats(-0.6, 0.6),
       yaw_err=st.floats(-0.25, 0.25), roll=st.floats(-0.6, 0.6), pitch=st.floats(-0.2, 0.2),
       gate_yaw=st.floats(-0.4, 0.4))
def test_gate_centre_projects_to_opening_centroid(dist: float, lat: float, vert: float, yaw_err: float,
                                                  roll: float, pitch: float, gate_yaw: float) -> None:
    track = Track("one", (Gate(GATE.position_ned_m, gate_yaw),), ONE_GATE.start)
    renderer = Renderer(track, CAM, seed=0, style=PLAIN)
    pos = GATE.pos + np.array([-dist, lat, vert])
    yaw = math.atan2(-lat, dist) + yaw_err
    rot = euler_to_rot(roll, pitch, yaw)
    out = renderer.render(pos, rot, 0)
    assume(out.gate_visibility is not None and out.gate_visibility.visibility == "visible")
    assert out.gate_pose is not None
    # Ground truth → gate centre in NED → pixel, then compare with the rendered opening.
    centre_ned, _ = gate_world_from_pose(*out.gate_pose, pos, rot)
    uv, _ = renderer.project_ned(centre_ned, pos, rot)
    cu, cv_ = opening_centroid(out.image_rgb)
    assert math.hypot(uv[0, 0] - cu, uv[0, 1] - cv_) < 3.0
    # Stronger: the centroid of the analytically projected opening square agrees to < 1 px.
    o = GATE_OPENING_M / 2
    corners = track.gates[0].pos + np.array([[0, -o, -o], [0, o, -o], [0, o, o], [0, -o, o]]) @ track.gates[0].rot_g2n.T
    quad, _ = renderer.project_ned(corners, pos, rot)
    m = cv2.moments(quad.astype(np.float32))
    assert math.hypot(m["m10"] / m["m00"] - cu, m["m01"] / m["m00"] - cv_) < 1.0


@pytest.mark.slow
@SETTINGS
@given(x=st.floats(-0.3, 0.3), y=st.floats(-0.65, 0.65), z=st.floats(-0.65, 0.65), roll=st.floats(-math.pi, math.pi),
       pitch=st.floats(-1.4, 1.4), yaw=st.floats(-math.pi, math.pi))
def test_gate_straddling_camera_matches_raycast(x: float, y: float, z: float, roll: float, pitch: float,
                                                yaw: float) -> None:
    """Drone inside the gate: corners behind the camera are clipped, no mirrored bars."""
    renderer = Renderer(ONE_GATE, CAM, seed=0, style=PLAIN)
    pos = GATE.pos + np.array([x, y, z])
    rot = euler_to_rot(roll, pitch, yaw)
    out = renderer.render(pos, rot, 0)
    assert_bars_match(renderer, ONE_GATE, pos, rot, out.image_rgb)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7])
def test_inside_gate_plane_explicit(yaw: float) -> None:
    renderer = Renderer(ONE_GATE, CAM, seed=0, style=PLAIN)
    pos = GATE.pos.copy()
    rot = euler_to_rot(0.0, 0.0, yaw)
    img = renderer.render(pos, rot, 0).image_rgb
    red = red_mask(img)
    if yaw in (0.0, math.pi):  # looking along the passage from the centre: the bars are all off-image
        assert not red.any()
    else:  # looking along the gate plane: the far side bar in the middle column band, top/bottom bars at rows 0/H
        assert red.any()
    assert_bars_match(renderer, ONE_GATE, pos, rot, img)


@pytest.mark.slow
@SETTINGS
@given(dist=st.floats(0.3, 12.0), lat=st.floats(-4.0, 4.0), vert=st.floats(-1.5, 1.5),
       yaw=st.floats(-math.pi, math.pi), roll=st.floats(-1.0, 1.0), pitch=st.floats(-0.8, 0.8))
def test_general_poses_match_raycast(dist: float, lat: float, vert: float, yaw: float, roll: float,
                                     pitch: float) -> None:
    track = Track("two", (GATE, Gate((8.0, 1.0, -2.5), 0.5)), ONE_GATE.start)
    renderer = Renderer(track, CAM, seed=0, style=PLAIN)
    pos = GATE.pos + np.array([-dist, lat, vert])
    rot = euler_to_rot(roll, pitch, yaw)
    img = renderer.render(pos, rot, 0).image_rgb
    assert_bars_match(renderer, track, pos, rot, img)


# ------------------------------------------------------------------------ ground


@pytest.mark.parametrize("fog_m", [math.inf, 25.0])
@pytest.mark.parametrize("roll,pitch", [(0.0, math.pi / 2), (0.0, 1.2), (math.pi, 0.0), (2.0, 0.3), (-1.4, -0.2),
                                        (math.pi / 2, 0.0), (0.0, -math.pi / 2)])
def test_no_ground_above_horizon(fog_m: float, roll: float, pitch: float) -> None:
    style = dataclasses.replace(PLAIN, fog_m=fog_m)
    renderer = Renderer(FAR_GATE, CAM, seed=0, style=style)
    pos, rot = np.array([0.0, 0.0, -2.0]), euler_to_rot(roll, pitch, 0.4)
    img = renderer.render(pos, rot, None).image_rgb
    def sees_ground(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return pixel_rays_ned(renderer, rot, u, v)[..., 2] > 0.0

    sky = np.all(img == np.array(PLAIN.sky_zenith_rgb, np.uint8), axis=-1)
    # Wherever a ray misses the ground the pixel is pure sky (1 px tolerance at the horizon); with fog the
    # far ground may also be sky-coloured, so only non-sky pixels are checked.
    vv, uu = np.mgrid[0:200, 0:200].astype(float)
    assert_edges_within_1px(~sky | sees_ground(uu, vv), sees_ground)
    if math.isinf(fog_m):
        assert_edges_within_1px(ground_mask(img), sees_ground)
    if pitch == math.pi / 2:  # straight up: all sky
        assert sky.all()


def test_drone_on_the_ground_renders() -> None:
    renderer = Renderer(paper_track(), CAM, seed=1)
    out = renderer.render(np.array([0.0, 0.0, 0.0]), np.eye(3), 0)
    assert out.image_rgb.shape == (200, 200, 3)


# ------------------------------------------------------------------------ visibility


def test_visibility_labels() -> None:
    # The far gate's frame hides behind the near gate's frame: partly (6.2 m) or entirely (6.0 m).
    near = Gate((5.7, 0.0, -2.0), 0.0)
    pos, rot = np.array([0.0, 0.0, -2.0]), np.eye(3)
    for far_n, hidden_entirely in ((6.2, False), (6.0, True)):
        track = Track("stack", (near, Gate((far_n, 0.0, -2.0), 0.0)), ONE_GATE.start)
        renderer = Renderer(track, CAM, seed=0, style=PLAIN)
        v0 = renderer.render(pos, rot, 0).gate_visibility
        out1 = renderer.render(pos, rot, 1)
        v1 = out1.gate_visibility
        assert v0 is not None and v0.visibility == "visible" and v0.frac_in_view == 1.0
        assert v0.frac_unoccluded == 1.0
        assert v1 is not None and v1.visibility == "occluded" and v1.in_front and v1.frac_in_view == 1.0
        assert (v1.pixels == 0) == hidden_entirely and v1.frac_unoccluded < 0.5
        assert out1.labels is not None and set(np.unique(out1.labels)) <= {0, 1, 2}
    behind = renderer.render(np.array([10.0, 0.0, -2.0]), rot, 0).gate_visibility
    assert behind is not None and behind.visibility == "not_visible" and not behind.in_front
    edge = renderer.render(pos, euler_to_rot(0.0, 0.0, math.radians(42)), 0).gate_visibility
    assert edge is not None and edge.visibility == "partial" and 0.05 < edge.frac_in_view < 0.9


def test_any_gate_pixels_tell_an_empty_frame_from_one_showing_another_gate() -> None:
    near, far = Gate((5.7, 0.0, -2.0), 0.0), Gate((12.0, 0.0, -2.0), 0.0)
    renderer = Renderer(Track("pair", (near, far), ONE_GATE.start), CAM, seed=0, style=PLAIN)
    pos, rot = np.array([0.0, 0.0, -2.0]), np.eye(3)
    both = renderer.render(pos, rot, 0)
    assert both.gate_visibility is not None and both.any_gate_px is not None
    assert both.any_gate_px > both.gate_visibility.pixels > 0  # the far gate shows through the near one
    past = renderer.render(np.array([8.0, 0.0, -2.0]), rot, 0)  # the next gate is behind; the far one ahead
    assert past.gate_visibility is not None and past.gate_visibility.visibility == "not_visible"
    assert past.any_gate_px is not None and past.any_gate_px > 0
    done = renderer.render(np.array([8.0, 0.0, -2.0]), rot, None)  # no next gate: the other still counts
    assert done.gate_visibility is None and done.any_gate_px == past.any_gate_px
    away = renderer.render(pos, euler_to_rot(0.0, 0.0, math.pi), 0)  # facing away: nothing
    assert away.any_gate_px == 0
    assert renderer.render(pos, rot, 0, with_visibility=False).any_gate_px is None


def test_without_visibility_same_pixels_and_no_gate() -> None:
    renderer = Renderer(paper_track(), CAM, seed=4, distractors=6)
    pos, rot = np.array([1.0, 0.5, -2.0]), euler_to_rot(0.1, 0.05, 0.2)
    a, b = renderer.render(pos, rot, 0), renderer.render(pos, rot, 0, with_visibility=False)
    assert np.array_equal(a.image_rgb, b.image_rgb)
    assert b.gate_visibility is None and b.labels is None and b.gate_pose == a.gate_pose
    for idx in (None, 7, -1):
        out = renderer.render(pos, rot, idx)
        assert out.gate_pose is None and out.gate_visibility is None and out.gate_center_px is None


# ------------------------------------------------------------------------ style


@pytest.mark.slow
def test_same_seed_same_pixels_different_seed_different_style() -> None:
    pos, rot = np.array([1.0, 0.0, -2.0]), euler_to_rot(0.1, -0.05, 0.1)
    imgs = [Renderer(paper_track(), CAM, seed=s, distractors=6).render(pos, rot, 0).image_rgb for s in (11, 11, 12)]
    assert np.array_equal(imgs[0], imgs[1])
    assert np.abs(imgs[0].astype(int) - imgs[2].astype(int)).mean() > 5.0
    styles = {Renderer(ONE_GATE, CAM, seed=s).style for s in range(8)}
    assert len(styles) == 8
    kinds = {Renderer(ONE_GATE, CAM, seed=s).style.ground_kind for s in range(30)}
    assert len(kinds) >= 4


def test_distractors_keep_clear_of_the_corridor() -> None:
    track = paper_track()
    renderer = Renderer(track, CAM, seed=5, distractors=12)
    n_bars = 4 * len(track.gates)
    centres = renderer._boxes.centres[renderer._boxes.owner_gate < 0]
    posts = 2 * len(track.gates) if renderer.style.posts else 0
    distractors = centres[posts:]
    assert len(renderer._boxes.centres) - n_bars - posts == len(distractors) > 0
    path = np.array([track.start.pos] + [g.pos for g in track.gates])[:, :2]
    for c in distractors:
        seg_d = [np.linalg.norm(c[:2] - (a + np.clip(np.dot(c[:2] - a, b - a) / np.dot(b - a, b - a), 0, 1) * (b - a)))
                 for a, b in zip(path[:-1], path[1:], strict=True)]
        assert min(seg_d) > 3.0
