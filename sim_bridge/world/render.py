"""Pinhole camera renderer for the simulator: sky, textured ground, gates and distractors.

The stand-in for AirSim's camera. One `Renderer` per flight (or per training
sequence): the seed draws the scene style once (domain randomisation: sky
gradient and clouds, a procedural ground texture, the gates' red shade, sun
direction, fog, distractor objects), and `render()` then only projects.

Conventions (the project's): world NED, body FRD, camera OpenCV (x right, y down,
z forward) mounted with a pitch-up tilt; p_cam = R_b2c · R_b2nᵀ · (p_ned − pos_ned).
Pixel centres sit at integer coordinates, so cx = (W − 1)/2, cy = (H − 1)/2 and
the image spans [−0.5, W − 0.5]; fx = (W/2) / tan(hfov/2), square pixels.

Drawing:
- Sky: a gradient over elevation (horizon colour → zenith colour), soft cloud
  blobs and a sun glow at fixed world directions, evaluated at 1/4 resolution
  (it is smooth) and upsampled.
- Ground: the plane d = 0, drawn with one `cv2.warpPerspective` of a periodic
  procedural texture through the ground homography H = K [r1 r2 t] A. Pixels
  whose ray does not hit the ground in front of the camera are masked exactly
  by the horizon half-plane, so there is no mirrored ground when looking up or
  rolled. Distance fog blends the ground into the horizon colour (this also
  hides texture aliasing near the horizon). The camera height used for the
  ground is clamped to ≥ 5 cm (a drone sitting on the ground).
- Gates (4 bars = boxes; optional support posts) and distractors (boxes and
  poles away from the flight corridor) are flat-shaded boxes. Back faces are
  culled, boxes are drawn far-to-near by centre distance (painter's order),
  every face that reaches behind the near plane (or far outside the image) is
  clipped in camera coordinates (Sutherland–Hodgman, z ≥ near plus a guard
  band) before projection, and filled with `cv2.fillConvexPoly` at 1/16-pixel
  vertex precision.

Visibility of the next gate (`with_visibility=True`): a uint8 ID buffer is drawn
in the same painter's order (0 = background, gate i → i + 1, 255 = posts and
distractors) and the next gate is also drawn alone. `any_gate_px` counts the
buffer's pixels of every gate, so a frame with no gate at all (an "empty" frame)
is told apart from one that shows only another gate. Then
- `in_front`: the gate centre is in front of the near plane;
- `frac_in_view`: the fraction of the gate's outer square (1.9 m × 1.9 m, sampled
  on a 15 × 15 grid in the gate plane) that lies in front of the camera and
  projects inside the image;
- `frac_unoccluded`: ID-buffer pixels of the next gate / pixels of the gate
  drawn alone (anything nearer occludes: gates, posts, distractors);
- `visibility`: "not_visible" if not in_front, frac_in_view < 0.05 or the gate
  alone covers no pixel (e.g. beyond far_m); else "occluded" if
  frac_unoccluded < 0.5 (0 when hidden entirely); else "partial" if
  frac_in_view < 0.9 or frac_unoccluded < 0.9; else "visible".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from app.core.frames import FloatArray, body_to_camera_rot, gate_pose_body
from sim_bridge.world.scene import (
    _FACES,
    TEXTURE_M_PER_PX,
    TEXTURE_TILE_PX,
    ImageRGB,
    SceneStyle,
    _build_boxes,
    _hsv,
    camera_look,
    make_backdrop,
    make_ground_texture,
)
from sim_bridge.world.tracks import GATE_OUTER_M, Track

SHIFT_BITS = 4  # fillConvexPoly vertex precision: 1/16 px
_SHIFT_SCALE = float(1 << SHIFT_BITS)
GUARD_BAND = 4.0  # clip polygons to 4× the half field of view so fixed-point coordinates stay small
SKY_DOWNSAMPLE = 4
MIN_CAMERA_HEIGHT_M = 0.05
VISIBLE_FRAC = 0.9
OCCLUDED_FRAC = 0.5
IN_VIEW_MIN_FRAC = 0.05
MAX_GATES = 254



@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 200
    height_px: int = 200
    hfov_rad: float = math.radians(90.0)
    tilt_up_rad: float = 0.0  # pitch-up mount
    near_m: float = 0.05
    far_m: float = 80.0

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(f"camera: image must be at least 8×8 px, got {self.width_px}×{self.height_px}")
        if not 0.0 < self.hfov_rad < math.pi:
            raise ValueError(f"camera: hfov_rad must be in (0, π), got {self.hfov_rad}")
        if not 0.0 < self.near_m < self.far_m:
            raise ValueError(f"camera: need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels; fx = (W/2)/tan(hfov/2), pixel centres at integers."""
        fx = (self.width_px / 2.0) / math.tan(self.hfov_rad / 2.0)
        return fx, fx, (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0

    @property
    def k_matrix(self) -> FloatArray:
        fx, fy, cx, cy = self.intrinsics
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def rot_b2c(self) -> FloatArray:
        return body_to_camera_rot(self.tilt_up_rad)


@dataclass(frozen=True)
class GateVisibility:
    in_front: bool
    frac_in_view: float
    frac_unoccluded: float
    visibility: str  # "visible" | "partial" | "occluded" | "not_visible"
    pixels: int  # unoccluded pixels of the next gate in the image


@dataclass(frozen=True)
class RenderOutput:
    image_rgb: ImageRGB  # H×W×3 uint8, RGB, clean (apply sim_bridge.world.disturbances afterwards)
    next_gate_index: int | None
    gate_pose: tuple[float, float, float, float] | None  # (r, θ, ψ, φ), app.core.frames.gate_pose_body
    gate_center_px: tuple[float, float] | None  # projected gate centre (u, v); None when behind
    gate_visibility: GateVisibility | None  # None without with_visibility or without a next gate
    labels: NDArray[np.uint8] | None  # H×W ID buffer (module docstring) with_visibility
    any_gate_px: int | None  # ID-buffer pixels of any gate (the next or another); None without with_visibility


def _clip_polygon(poly: list[tuple[float, float, float]],
                  planes: tuple[tuple[float, float, float, float], ...]) -> list[tuple[float, float, float]]:
    """Sutherland–Hodgman: keep the part of a convex polygon with a·x + b·y + c·z + d ≥ 0 for every plane."""
    for a, b, c, d in planes:
        if not poly:
            break
        out: list[tuple[float, float, float]] = []
        prev = poly[-1]
        dp = a * prev[0] + b * prev[1] + c * prev[2] + d
        for cur in poly:
            dc = a * cur[0] + b * cur[1] + c * cur[2] + d
            if (dp >= 0.0) != (dc >= 0.0):
                t = dp / (dp - dc)
                out.append((prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1]),
                            prev[2] + t * (cur[2] - prev[2])))
            if dc >= 0.0:
                out.append(cur)
            prev, dp = cur, dc
        poly = out
    return poly


def _clip_polygon_2d(poly: list[tuple[float, float]], a: float, b: float, c: float) -> list[tuple[float, float]]:
    """Keep the part of a convex 2-D polygon with a·u + b·v + c ≥ 0."""
    out = [(p[0], p[1], 0.0) for p in poly]
    return [(p[0], p[1]) for p in _clip_polygon(out, ((a, b, 0.0, c),))]


class Renderer:
    """Renders the clean camera image of a track from a drone pose; see the module docstring.

    `seed` draws the style, texture, clouds and distractor layout (independent streams, so the number
    of distractors does not change the look); `style=` overrides the drawn style (e.g. `SceneStyle.plain()`).
    Construction costs ~50–100 ms (texture FFTs); `render` keeps no state and may run in any thread.
    """

    def __init__(self, track: Track, camera: CameraConfig, seed: int, distractors: int = 0,
                 *, style: SceneStyle | None = None, family: str = "classic") -> None:
        if len(track.gates) > MAX_GATES:
            raise ValueError(f"renderer: at most {MAX_GATES} gates (uint8 ID buffer), got {len(track.gates)}")
        self.track, self.camera, self.seed, self.distractors = track, camera, seed, distractors
        # Independent streams (a fifth for the backdrop leaves the first four, and so `classic`, unchanged).
        style_rng, tex_rng, box_rng, sky_rng, backdrop_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5))
        self.style = style if style is not None else SceneStyle.for_family(family, style_rng)
        st = self.style
        w, h = camera.width_px, camera.height_px
        self._fx, self._fy, self._cx, self._cy = camera.intrinsics
        self._k = camera.k_matrix
        self._rot_b2c = camera.rot_b2c

        tile = make_ground_texture(st, tex_rng)
        self._texture = np.tile(tile, (3, 3, 1))  # 3 × 3 periods: the camera always sits in the middle one
        self._fog_rgb = tuple(float(c) for c in st.sky_horizon_rgb)
        self._fog_img = np.empty((h, w, 3), np.uint8)
        self._fog_img[:] = st.sky_horizon_rgb
        c, s = math.cos(st.ground_rotation_rad), math.sin(st.ground_rotation_rad)
        self._tex_m = TEXTURE_M_PER_PX * np.array([[c, -s], [s, c]])  # texel (u, v) → (n, e) metres
        self._tex_m_inv = np.linalg.inv(self._tex_m)
        self._tex_origin_ne = tex_rng.uniform(-50.0, 50.0, size=2)
        self._cover_m = TEXTURE_TILE_PX * TEXTURE_M_PER_PX  # ground radius that the 3 × 3 texture always covers

        # Low-resolution ray grid for the sky / fog, aligned with cv2.resize's pixel-centre convention.
        self._lw, self._lh = max(2, math.ceil(w / SKY_DOWNSAMPLE)), max(2, math.ceil(h / SKY_DOWNSAMPLE))
        us = ((np.arange(self._lw) + 0.5) * w / self._lw - 0.5 - self._cx) / self._fx
        vs = ((np.arange(self._lh) + 0.5) * h / self._lh - 0.5 - self._cy) / self._fy
        rays = np.stack(np.broadcast_arrays(us[None, :], vs[:, None], np.ones((1, 1))), axis=-1)
        self._rays_low = (rays / np.linalg.norm(rays, axis=-1, keepdims=True)).reshape(-1, 3).T.copy()
        self._sky_hor = np.array(st.sky_horizon_rgb, float)[:, None]
        self._sky_span = np.array(st.sky_zenith_rgb, float)[:, None] - self._sky_hor
        n_cl = st.clouds
        az, el = sky_rng.uniform(-math.pi, math.pi, n_cl), sky_rng.uniform(0.05, 0.9, n_cl)
        self._cloud_dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)], axis=1)
        self._cloud_k = 2.0 / sky_rng.uniform(0.08, 0.3, n_cl) ** 2  # 2 / angular radius²
        self._cloud_alpha = sky_rng.uniform(0.3, 0.8, n_cl)
        self._cloud_rgb = np.array([_hsv(0.6, 0.03, sky_rng.uniform(0.8, 1.0)) for _ in range(n_cl)], float)

        self._boxes = _build_boxes(track, st, distractors, box_rng)
        self._backdrop = make_backdrop(st, backdrop_rng)
        if self._backdrop is not None:  # full-resolution rays: the backdrop has detail, unlike the sky
            us_f = (np.arange(w) - self._cx) / self._fx
            vs_f = (np.arange(h) - self._cy) / self._fy
            rays_f = np.stack(np.broadcast_arrays(us_f[None, :], vs_f[:, None], np.ones((1, 1))), axis=-1)
            self._rays_full = (rays_f / np.linalg.norm(rays_f, axis=-1, keepdims=True)).reshape(-1, 3).T.copy()
        tx, ty = (w / 2.0) / self._fx, (h / 2.0) / self._fy
        self._tan_half = (tx, ty)
        gx, gy = GUARD_BAND * tx, GUARD_BAND * ty
        self._clip_planes = ((0.0, 0.0, 1.0, -camera.near_m), (-1.0, 0.0, gx, 0.0), (1.0, 0.0, gx, 0.0),
                             (0.0, -1.0, gy, 0.0), (0.0, 1.0, gy, 0.0))
        g = np.linspace(-GATE_OUTER_M / 2.0, GATE_OUTER_M / 2.0, 15)
        grid_g = np.stack(np.broadcast_arrays(0.0, g[:, None], g[None, :]), axis=-1).reshape(-1, 3)
        self._gate_grids = np.array([gate.pos + grid_g @ gate.rot_g2n.T for gate in track.gates])

    # -------------------------------------------------------------------- public

    def world_to_camera(self, rot_b2n: FloatArray) -> FloatArray:
        """R_w2c = R_b2c · R_b2nᵀ."""
        return self._rot_b2c @ np.asarray(rot_b2n, dtype=float).T

    def project_ned(self, points_ned_m: FloatArray, pos_ned_m: FloatArray,
                    rot_b2n: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixel coordinates (N, 2) and camera depth z (N,) of NED points; uv is meaningless where z ≤ 0."""
        p_c = (np.atleast_2d(points_ned_m) - np.asarray(pos_ned_m, dtype=float)) @ self.world_to_camera(rot_b2n).T
        z = p_c[:, 2]
        zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
        uv = np.stack([self._fx * p_c[:, 0] / zs + self._cx, self._fy * p_c[:, 1] / zs + self._cy], axis=1)
        return uv, z

    def render(self, pos_ned_m: FloatArray, rot_b2n: FloatArray, next_gate_index: int | None,
               with_visibility: bool = True) -> RenderOutput:
        pos = np.asarray(pos_ned_m, dtype=float)
        rot_w2c = self.world_to_camera(rot_b2n)
        img = self._background(pos, rot_w2c)
        n_gates = len(self.track.gates)
        nxt = next_gate_index if next_gate_index is not None and 0 <= next_gate_index < n_gates else None
        labels = np.zeros(img.shape[:2], np.uint8) if with_visibility else None
        alone = np.zeros(img.shape[:2], np.uint8) if labels is not None else None
        self._draw_boxes(img, labels, alone, nxt, pos, rot_w2c)
        img = camera_look(img, self.style)

        gate_pose = centre_px = vis = None
        if nxt is not None:
            gate = self.track.gates[nxt]
            gate_pose = gate_pose_body(pos, np.asarray(rot_b2n, dtype=float), gate.pos, gate.yaw_rad)
            uv, z = self.project_ned(gate.pos, pos, rot_b2n)
            in_front = bool(z[0] > self.camera.near_m)
            centre_px = (float(uv[0, 0]), float(uv[0, 1])) if in_front else None
            if labels is not None and alone is not None:
                vis = self._visibility(nxt, in_front, labels, alone, pos, rot_b2n)
        # Gate ids are 1..n_gates; 255 marks posts and distractors (module docstring).
        any_px = None if labels is None else int(np.count_nonzero((labels >= 1) & (labels <= n_gates)))
        return RenderOutput(img, nxt, gate_pose, centre_px, vis, labels, any_px)

    # -------------------------------------------------------------------- background

    def _background(self, pos: FloatArray, rot_w2c: FloatArray) -> ImageRGB:
        st, w, h = self.style, self.camera.width_px, self.camera.height_px
        rot_c2n = rot_w2c.T
        # Channel-first (3, n) arrays: numpy is slow on a trailing axis of length 3.
        dirs = rot_c2n @ self._rays_low  # (3, h·w) unit rays in NED
        down = dirs[2]
        t = np.clip(-down, 0.0, 1.0) ** 0.6  # elevation gradient, horizon → zenith
        sky = self._sky_hor + self._sky_span * t
        if len(self._cloud_dirs):
            cosang = self._cloud_dirs @ dirs  # (clouds, n)
            # Soft blob: alpha · exp(−angle² / r²) with 1 − cos ≈ angle²/2; clouds stay above the horizon.
            wgt = self._cloud_alpha[:, None] * np.exp((cosang - 1.0) * self._cloud_k[:, None])
            wgt *= np.clip(-down * 8.0, 0.0, 1.0)
            total = wgt.sum(axis=0)
            a = np.clip(total, 0.0, 1.0)
            cloud = (self._cloud_rgb.T @ wgt) / np.maximum(total, 1e-9)
            sky = sky * (1.0 - a) + cloud * a
        if st.sun_glow > 0.0:
            sky += (255.0 * st.sun_glow) * np.maximum(0.0, np.asarray(st.sun_dir_ned) @ dirs) ** 24
        sky_u8 = cv2.merge([np.clip(ch, 0, 255).astype(np.uint8).reshape(self._lh, self._lw) for ch in sky])
        sky_img = cv2.resize(sky_u8, (w, h), interpolation=cv2.INTER_LINEAR)
        if self._backdrop is not None:
            sky_img = self._backdrop_view(rot_c2n)

        # Ground: clamp the camera to ≥ 5 cm above d = 0 so the homography never degenerates.
        cam = pos.copy()
        cam[2] = min(cam[2], -MIN_CAMERA_HEIGHT_M)
        height = -cam[2]
        cam_tex = self._tex_m_inv @ (cam[:2] - self._tex_origin_ne)
        shift = (np.floor(cam_tex / TEXTURE_TILE_PX) - 1.0) * TEXTURE_TILE_PX  # camera in the middle period
        origin = self._tex_origin_ne + self._tex_m @ shift
        a_tex = np.array([[self._tex_m[0, 0], self._tex_m[0, 1], origin[0]],
                          [self._tex_m[1, 0], self._tex_m[1, 1], origin[1]], [0.0, 0.0, 1.0]])
        # Ground point (n, e, 0) → camera: R_w2c[:, 0] n + R_w2c[:, 1] e + t, t = −R_w2c cam.
        h_ground = self._k @ np.column_stack([rot_w2c[:, 0], rot_w2c[:, 1], -rot_w2c @ cam])
        h_img_from_tex = h_ground @ a_tex
        try:
            h_tex_from_img = np.linalg.inv(h_img_from_tex)
        except np.linalg.LinAlgError:  # camera exactly in the ground plane direction; all sky
            return sky_img
        # Down component of the unnormalised ray through pixel (u, v): a u + b v + c (> 0: hits the ground).
        r20, r21, r22 = rot_c2n[2]
        a, b = r20 / self._fx, r21 / self._fy
        c = r22 - a * self._cx - b * self._cy
        rect = [(-1.0, -1.0), (w + 0.0, -1.0), (w + 0.0, h + 0.0), (-1.0, h + 0.0)]
        # With fog, ground beyond the texture's coverage has g = 0; since |ray| ≥ 1 it lies where
        # a u + b v + c < height / cover, so only the bounding box of the rest needs warping.
        thresh = 0.0 if math.isinf(st.fog_m) else height / self._cover_m
        ground_poly = np.array(_clip_polygon_2d(rect, a, b, c - thresh)).reshape(-1, 2)
        if len(ground_poly) < 3:
            return sky_img
        lo, hi = ground_poly.min(axis=0), ground_poly.max(axis=0)
        x0, y0 = max(0, math.floor(lo[0]) - 1), max(0, math.floor(lo[1]) - 1)
        x1, y1 = min(w, math.ceil(hi[0]) + 2), min(h, math.ceil(hi[1]) + 2)
        if x1 <= x0 or y1 <= y0:
            return sky_img
        ground = self._fog_img.copy()  # what the upsampled fog weight may bleed onto outside the box
        roi = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        # Without fog the ground reaches the horizon: tile it (slower); with fog it fades out inside the texture.
        border = cv2.BORDER_WRAP if math.isinf(st.fog_m) else cv2.BORDER_CONSTANT
        ground[y0:y1, x0:x1] = cv2.warpPerspective(self._texture, h_tex_from_img @ roi, (x1 - x0, y1 - y0),
                                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                                   borderMode=border, borderValue=self._fog_rgb)

        # Ground weight g: 1 − fog, fading to 0 before the texture's coverage ends; 0 above the horizon.
        if math.isinf(st.fog_m):
            g3 = np.full((h, w, 3), 255, np.uint8)
        else:
            dist = height / np.maximum(down, 1e-6)  # ray length to d = 0
            g = np.exp(-dist / st.fog_m) * np.clip((self._cover_m - dist) / (0.25 * self._cover_m), 0.0, 1.0)
            g_low = (255.0 * g).astype(np.uint8).reshape(self._lh, self._lw)
            g3 = cv2.resize(cv2.merge([g_low, g_low, g_low]), (w, h), interpolation=cv2.INTER_LINEAR)
        sky_poly = _clip_polygon_2d(rect, -a, -b, -c)  # a u + b v + c ≤ 0: the ray misses the ground
        if len(sky_poly) >= 3:
            cv2.fillConvexPoly(g3, np.round(np.array(sky_poly) * _SHIFT_SCALE).astype(np.int32), (0, 0, 0),
                               cv2.LINE_8, SHIFT_BITS)
        # out = ground · g + sky · (1 − g), in uint8 with g in 1/255 steps.
        return cv2.add(cv2.multiply(ground, g3, scale=1.0 / 255.0),
                       cv2.multiply(sky_img, cv2.subtract(255, g3), scale=1.0 / 255.0))

    def _backdrop_view(self, rot_c2n: FloatArray) -> ImageRGB:
        """The world-fixed equirectangular backdrop seen along every pixel's ray."""
        bh, bw = self._backdrop.shape[:2]  # type: ignore[union-attr]
        d = rot_c2n @ self._rays_full
        az = np.arctan2(d[1], d[0])
        el = np.arcsin(np.clip(-d[2], -1.0, 1.0))
        mx = ((az + math.pi) / (2.0 * math.pi) * bw - 0.5).astype(np.float32).reshape(self.camera.height_px, -1)
        my = ((math.pi / 2.0 - el) / math.pi * bh - 0.5).astype(np.float32).reshape(self.camera.height_px, -1)
        return cv2.remap(self._backdrop, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)  # type: ignore[arg-type,return-value]

    # -------------------------------------------------------------------- boxes

    def _draw_boxes(self, img: ImageRGB, labels: NDArray[np.uint8] | None, alone: NDArray[np.uint8] | None,
                    nxt: int | None, pos: FloatArray, rot_w2c: FloatArray) -> None:
        bx, cam = self._boxes, self.camera
        if len(bx.centres) == 0:
            return
        pc = (bx.corners - pos) @ rot_w2c.T  # (N, 8, 3) camera frame
        x, y, z = pc[..., 0], pc[..., 1], pc[..., 2]
        tx, ty = self._tan_half
        out = ((z < cam.near_m).all(1) | (z > cam.far_m).all(1) | (x > z * tx).all(1) | (-x > z * tx).all(1)
               | (y > z * ty).all(1) | (-y > z * ty).all(1))
        keep = np.flatnonzero(~out)
        if len(keep) == 0:
            return
        dist = np.linalg.norm(bx.centres[keep] - pos, axis=1)
        keep = keep[np.argsort(-dist, kind="stable")]  # painter's order: far to near
        front = np.einsum("nfk,nfk->nf", bx.face_normals[keep], pos - bx.face_points[keep]) > 0.0
        pk = pc[keep]
        zk = pk[..., 2]
        gx, gy = GUARD_BAND * tx, GUARD_BAND * ty
        ok = (zk >= cam.near_m) & (np.abs(pk[..., 0]) <= zk * gx) & (np.abs(pk[..., 1]) <= zk * gy)
        zs = np.where(ok, zk, 1.0)
        uv = np.stack([self._fx * pk[..., 0] / zs + self._cx, self._fy * pk[..., 1] / zs + self._cy], axis=-1)
        pts_fixed = np.ascontiguousarray(np.round(uv * _SHIFT_SCALE).astype(np.int32)[:, _FACES])  # (K,6,4,2)
        face_ok = ok[:, _FACES].all(-1)
        rows, faces = np.nonzero(front)
        for r, f in zip(rows.tolist(), faces.tolist(), strict=True):
            if face_ok[r, f]:
                poly = pts_fixed[r, f]
            else:
                clipped = _clip_polygon([tuple(p) for p in pk[r, _FACES[f]].tolist()], self._clip_planes)
                if len(clipped) < 3:
                    continue
                cp = np.array(clipped)
                uvc = np.stack([self._fx * cp[:, 0] / cp[:, 2] + self._cx, self._fy * cp[:, 1] / cp[:, 2] + self._cy],
                               axis=1)
                poly = np.round(uvc * _SHIFT_SCALE).astype(np.int32)
            b = int(keep[r])
            cv2.fillConvexPoly(img, poly, bx.face_rgb[b][f], cv2.LINE_8, SHIFT_BITS)
            if labels is not None and alone is not None:
                cv2.fillConvexPoly(labels, poly, bx.label[b], cv2.LINE_8, SHIFT_BITS)
                if bx.owner_gate[b] == nxt:
                    cv2.fillConvexPoly(alone, poly, 1, cv2.LINE_8, SHIFT_BITS)

    def _visibility(self, nxt: int, in_front: bool, labels: NDArray[np.uint8], alone: NDArray[np.uint8],
                    pos: FloatArray, rot_b2n: FloatArray) -> GateVisibility:
        w, h = self.camera.width_px, self.camera.height_px
        uv, z = self.project_ned(self._gate_grids[nxt], pos, rot_b2n)
        inside = ((z > self.camera.near_m) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5)
                  & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5))
        frac_in_view = float(inside.mean())
        n_alone = int(cv2.countNonZero(alone))
        n_seen = int(np.count_nonzero(labels == nxt + 1))
        frac_unocc = n_seen / n_alone if n_alone > 0 else 0.0
        if not in_front or frac_in_view < IN_VIEW_MIN_FRAC or n_alone == 0:
            label = "not_visible"
        elif frac_unocc < OCCLUDED_FRAC:
            label = "occluded"
        elif frac_in_view < VISIBLE_FRAC or frac_unocc < VISIBLE_FRAC:
            label = "partial"
        else:
            label = "visible"
        return GateVisibility(in_front, frac_in_view, frac_unocc, label, n_seen)
