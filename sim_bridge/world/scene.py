"""The simulated scene a `Renderer` projects: the style a seed draws once per flight (domain randomisation:
sky gradient and clouds, a procedural ground texture, the gates' red shade, sun direction, fog), and the
flat-shaded boxes of the gates, their posts and the distractors away from the flight corridor.

Style families (`SceneStyle.for_family`), so a network cannot learn one world's shortcuts:

- `classic`: the look above, and nothing else (the default; the race benchmark flies it);
- `backdrop`: the sky replaced by a world-fixed procedural backdrop (fractal noise in two random colours,
  like a treeline or a hall's walls), gates of any hue and bar thickness, with or without posts;
- `clutter`: the classic world with occluders beside the approach that hide part of the gates, gates of
  any hue and bar thickness;
- `dim`: low light (gain, gamma), strong vignetting, near fog, gates of any hue;
- `patterns`: the sky replaced by a world-fixed backdrop of stripes and plaids, posterised fractal noise in
  a few flat colours, or line art; gates of any hue and bar thickness, with or without posts, sometimes
  occluded. Added for a wider spread of backdrops; not in `TRAINING_FAMILIES`, so the shipped networks'
  data commands (`--styles training`) draw what they drew before; name it in `--styles` to train on it;
- `shapes`: a backdrop of random geometric shapes in random colours, floating gates (no posts) of any hue
  and bar thickness. Never used for training (`HELD_OUT_FAMILY`): the out-of-distribution test.

Every family but `classic` also draws a camera look: vignetting, a global gain and gamma, and JPEG
re-encoding at a random quality (half the flights)."""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from app.core.frames import FloatArray, rot_z
from sim_bridge.world.tracks import GATE_BAR_M, GATE_OPENING_M, GATE_OUTER_M, Track

RGB = tuple[int, int, int]
ImageRGB = NDArray[np.uint8]
TEXTURE_TILE_PX = 512  # period of the ground texture
TEXTURE_M_PER_PX = 0.08  # → 41 m period; the texture holds 3 × 3 periods around the camera
GROUND_KINDS = ("noise", "grass", "checker", "patches", "tiles")
STYLE_FAMILIES = ("classic", "backdrop", "clutter", "dim", "patterns", "shapes")
HELD_OUT_FAMILY = "shapes"
TRAINING_FAMILIES = ("classic", "backdrop", "clutter", "dim")
BACKDROP_SIZE = (256, 1024)  # equirectangular: elevation +90°…−90° down the rows, azimuth −180°…180° across
OTHER_LABEL = 255  # ID-buffer value for posts and distractors
# Box corners: index = (sx > 0) + 2 (sy > 0) + 4 (sz > 0); faces as corner cycles, one per axis sign.
_SIGNS = np.array([[1 if i & 1 else -1, 1 if i & 2 else -1, 1 if i & 4 else -1] for i in range(8)], float)
_FACES = np.array([[1, 3, 7, 5], [0, 2, 6, 4], [2, 3, 7, 6], [0, 1, 5, 4], [4, 5, 7, 6], [0, 1, 3, 2]])
_FACE_AXIS_SIGN = ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0))

def _hsv(h: float, s: float, v: float) -> RGB:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return (round(255 * r), round(255 * g), round(255 * b))


@dataclass(frozen=True)
class SceneStyle:
    """Everything random about a scene's look; `random(rng)` draws it, `plain()` is for tests."""

    sky_zenith_rgb: RGB
    sky_horizon_rgb: RGB
    clouds: int
    sun_glow: float  # 0 = none
    ground_kind: str  # one of GROUND_KINDS, or "plain"
    ground_rgb_a: RGB
    ground_rgb_b: RGB
    ground_feature_m: float
    ground_rotation_rad: float
    fog_m: float  # e-folding distance of the ground fog; math.inf = none
    gate_rgb: RGB
    gate_jitter: float  # per-gate relative brightness spread
    posts: bool
    post_rgb: RGB
    sun_dir_ned: tuple[float, float, float]  # unit vector towards the sun
    ambient: float  # shade = ambient + (1 − ambient) · max(0, n · sun); 1 = no shading
    family: str = "classic"
    backdrop: str = "none"  # "none" (the sky), "fractal", "patterns" or "shapes"
    gate_bar_m: float = GATE_BAR_M  # the opening stays 1.6 m; the outer size grows with the bars
    occluders: float = 0.0  # per gate, the chance of an occluder beside its approach
    vignette: float = 0.0  # corner darkening: 1 − vignette · (r / r_corner)²
    gain: float = 1.0  # out = 255 · gain · (in / 255) ** gamma
    gamma: float = 1.0
    jpeg_quality: int = 0  # 0: none
    @classmethod
    def plain(cls) -> SceneStyle:
        """Uniform sky and ground, pure unshaded red gates, no posts, no fog."""
        return cls((110, 150, 230), (110, 150, 230), 0, 0.0, "plain", (60, 140, 60), (60, 140, 60), 1.0, 0.0,
                   math.inf, (230, 20, 20), 0.0, False, (90, 90, 90), (0.0, 0.0, -1.0), 1.0)

    @classmethod
    def random(cls, rng: np.random.Generator) -> SceneStyle:
        u = rng.uniform
        overcast = u() < 0.25
        sky_h = u(0.55, 0.64)
        zenith = _hsv(sky_h, u(0.0, 0.15) if overcast else u(0.35, 0.75), u(0.55, 0.95))
        horizon = _hsv(sky_h + u(-0.03, 0.03), u(0.0, 0.25), u(0.75, 1.0))

        def ground_colour() -> RGB:
            h = u(0.0, 1.0)
            if h < 0.06 or h > 0.93:  # keep saturated reds for the gates and the red distractors
                h = u(0.08, 0.45)
            return _hsv(h, u(0.1, 0.7), u(0.2, 0.8))

        gate = _hsv(u(-0.03, 0.02), u(0.7, 1.0), u(0.55, 0.95))
        az, el = u(-math.pi, math.pi), u(0.3, 1.3)
        sun = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el))
        return cls(zenith, horizon, int(rng.integers(0, 7)), 0.0 if overcast else u(0.0, 0.6),
                   GROUND_KINDS[int(rng.integers(len(GROUND_KINDS)))], ground_colour(), ground_colour(),
                   u(0.3, 4.0), u(-math.pi, math.pi), u(20.0, 90.0), gate, u(0.0, 0.15), bool(u() < 0.7),
                   _hsv(u(0, 1), u(0.0, 0.3), u(0.2, 0.7)), sun, u(0.45, 0.75))


    @classmethod
    def for_family(cls, family: str, rng: np.random.Generator) -> SceneStyle:
        """A style of `family` (STYLE_FAMILIES). `classic` draws exactly what `random` draws."""
        if family not in STYLE_FAMILIES:
            raise ValueError(f"unknown style family {family!r}; known: {', '.join(STYLE_FAMILIES)}")
        base = cls.random(rng)
        if family == "classic":
            return base
        u = rng.uniform
        look = {"vignette": u(0.0, 0.4), "gain": u(0.75, 1.25), "gamma": u(0.8, 1.25),
                "jpeg_quality": int(rng.integers(35, 95)) if u() < 0.5 else 0, "family": family}
        any_gate = _hsv(u(0.0, 1.0), u(0.5, 1.0), u(0.45, 0.95))
        bar = u(0.08, 0.25)
        if family == "backdrop":
            return replace(base, backdrop="fractal", gate_rgb=any_gate, gate_bar_m=bar, posts=bool(u() < 0.5),
                           **look)
        if family == "clutter":
            return replace(base, gate_rgb=any_gate if u() < 0.6 else base.gate_rgb, gate_bar_m=bar,
                           occluders=u(0.4, 0.9), **look)
        if family == "dim":
            look.update(gain=u(0.3, 0.6), gamma=u(1.1, 1.6), vignette=u(0.3, 0.7))
            return replace(base, gate_rgb=any_gate, fog_m=u(10.0, 30.0), sun_glow=0.0, **look)
        if family == "patterns":
            return replace(base, backdrop="patterns", gate_rgb=any_gate, gate_bar_m=bar, posts=bool(u() < 0.5),
                           occluders=u(0.2, 0.7) if u() < 0.4 else 0.0, **look)
        return replace(base, backdrop="shapes", gate_rgb=any_gate, gate_bar_m=bar, posts=False, **look)


def make_backdrop(style: SceneStyle, rng: np.random.Generator) -> ImageRGB | None:
    """The equirectangular backdrop (BACKDROP_SIZE) that replaces the sky, or None for the sky."""
    h, w = BACKDROP_SIZE
    if style.backdrop == "none":
        return None
    u = rng.uniform
    if style.backdrop == "fractal":
        a = np.array(_hsv(u(0, 1), u(0.1, 0.8), u(0.15, 0.9)), np.float32)
        b = np.array(_hsv(u(0, 1), u(0.1, 0.8), u(0.15, 0.9)), np.float32)
        field = _periodic_noise(rng, w, u(4.0, 40.0), u(1.4, 2.6))[:h]  # periodic across the azimuth
        t = 0.5 + 0.5 * np.tanh(u(0.6, 1.5) * field)
        return np.clip(a + (b - a) * t[..., None], 0, 255).astype(np.uint8)
    if style.backdrop == "patterns":
        return _pattern_backdrop(rng, h, w)
    import cv2

    img = np.empty((h, w, 3), np.uint8)
    img[:] = _hsv(u(0, 1), u(0.0, 0.8), u(0.2, 0.9))
    for _ in range(int(rng.integers(60, 160))):
        colour = tuple(int(c) for c in _hsv(u(0, 1), u(0.0, 1.0), u(0.1, 1.0)))
        cx, cy = int(u(0, w)), int(u(0, h))
        size = int(u(4, 60))
        kind = int(rng.integers(3))
        if kind == 0:
            cv2.rectangle(img, (cx, cy), (cx + size, cy + int(u(4, 60))), colour, -1)
        elif kind == 1:
            cv2.circle(img, (cx, cy), size // 2, colour, -1)
        else:
            pts = np.array([[cx + int(u(-size, size)), cy + int(u(-size, size))] for _ in range(3)], np.int32)
            cv2.fillConvexPoly(img, pts, colour)
    return img


def _pattern_backdrop(rng: np.random.Generator, h: int, w: int) -> ImageRGB:
    """Stripes or plaid (one or two oriented waves), posterised fractal noise, or line art, in 2–4 flat
    colours; periodic across the azimuth but for the line art."""
    import cv2

    u = rng.uniform
    colours = np.array([_hsv(u(0, 1), u(0.0, 0.9), u(0.15, 0.95)) for _ in range(int(rng.integers(2, 5)))],
                       np.uint8)
    kind = int(rng.integers(3))
    if kind == 2:
        img = np.empty((h, w, 3), np.uint8)
        img[:] = colours[0]
        for _ in range(int(rng.integers(30, 120))):
            pts = np.cumsum(rng.normal(0.0, u(10, 80), (int(rng.integers(2, 6)), 2)), axis=0) + (u(0, w), u(0, h))
            colour = tuple(int(c) for c in colours[int(rng.integers(1, len(colours)))])
            cv2.polylines(img, [pts.astype(np.int32)], False, colour, int(rng.integers(1, 12)))
        return img
    if kind == 0:
        az = np.linspace(0.0, 2 * math.pi, w, endpoint=False, dtype=np.float32)[None, :]
        el = np.linspace(0.0, math.pi / 2, h, dtype=np.float32)[:, None] * (w / h / 4)  # same px scale as azimuth
        field = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(1, 3))):
            cycles = int(rng.integers(6, 90))  # whole cycles round the azimuth keep it seamless
            field += np.sin(cycles * (az + u(-2.0, 2.0) * el * 4) + u(0, 2 * math.pi)).astype(np.float32)
    else:
        field = _periodic_noise(rng, w, u(4.0, 40.0), u(1.2, 2.4))[:h]
    edges = np.quantile(field, np.linspace(0, 1, len(colours) + 1)[1:-1])
    return colours[np.searchsorted(edges, field)]


def camera_look(image: ImageRGB, style: SceneStyle) -> ImageRGB:
    """The family's camera look: gain and gamma, vignetting, JPEG re-encoding (identity for classic)."""
    if style.gain == 1.0 and style.gamma == 1.0 and style.vignette == 0.0 and not style.jpeg_quality:
        return image
    import cv2

    h, w = image.shape[:2]
    x = image.astype(np.float32) / 255.0
    out = style.gain * np.power(x, style.gamma)
    if style.vignette > 0.0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
        out *= (1.0 - style.vignette * r2)[..., None]
    img = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if style.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, style.jpeg_quality])
        if ok:
            img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED), np.uint8)
    return img


# ------------------------------------------------------------------------ ground texture


def _periodic_noise(rng: np.random.Generator, n: int, feature_px: float, beta: float,
                    stretch: float = 1.0, angle_rad: float = 0.0) -> NDArray[np.float32]:
    """Zero-mean, unit-std, n-periodic noise with spectrum ∝ f^−β, low-passed at 1/feature_px.

    `stretch` > 1 elongates features along `angle_rad` (grass-like streaks).
    """
    f = np.fft.fftfreq(n)
    fr = np.fft.rfftfreq(n)
    fy, fx = np.meshgrid(f, fr, indexing="ij")
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    fa, fb = fx * c + fy * s, -fx * s + fy * c
    rad = np.sqrt((fa * stretch) ** 2 + fb**2)
    rad[0, 0] = 1.0
    amp = rad ** (-beta / 2.0 - 0.5) * np.exp(-((rad * feature_px / 2.0) ** 2))
    amp[0, 0] = 0.0
    spec = np.fft.rfft2(rng.standard_normal((n, n))) * amp
    field = np.fft.irfft2(spec, s=(n, n))
    field = (field - field.mean()) / max(field.std(), 1e-9)
    return field.astype(np.float32)


def make_ground_texture(style: SceneStyle, rng: np.random.Generator, n: int = TEXTURE_TILE_PX) -> ImageRGB:
    """One n×n tile of a seamless (periodic) ground texture in the style's colours."""
    a = np.array(style.ground_rgb_a, np.float32)
    b = np.array(style.ground_rgb_b, np.float32)
    if style.ground_kind == "plain":
        return np.broadcast_to(a.astype(np.uint8), (n, n, 3)).copy()
    feat_px = max(2.0, style.ground_feature_m / TEXTURE_M_PER_PX)
    fine = _periodic_noise(rng, n, 1.5, 1.0)  # texel-scale grain, kept faint against aliasing
    kind = style.ground_kind
    if kind == "noise":
        t = 0.5 + 0.5 * np.tanh(0.9 * _periodic_noise(rng, n, feat_px, rng.uniform(1.6, 2.6)))
        detail = 0.06
    elif kind == "grass":
        t = 0.5 + 0.5 * np.tanh(0.7 * _periodic_noise(rng, n, feat_px * 2, 2.0))
        streak = _periodic_noise(rng, n, 1.5, 0.8, stretch=6.0, angle_rad=float(rng.uniform(0, math.pi)))
        fine = 0.5 * fine + streak
        detail = 0.12
    elif kind == "patches":
        field = _periodic_noise(rng, n, feat_px, 2.2)
        t = np.clip((field - rng.uniform(-0.4, 0.4)) / 0.25 * 0.5 + 0.5, 0.0, 1.0)
        detail = 0.08
    else:  # checker / tiles: periods dividing n keep the tile seamless
        period = n // int(2 ** rng.integers(2, 5)) if kind == "checker" else n // int(2 ** rng.integers(3, 6))
        ph = 2.0 * np.pi * np.arange(n) / period
        if kind == "checker":
            sig = np.sin(ph)[:, None] * np.sin(ph)[None, :]
            t = (0.5 + 0.5 * np.tanh(6.0 * sig)).astype(np.float32)
        else:
            line = np.maximum(np.abs(np.cos(ph / 2))[:, None], np.abs(np.cos(ph / 2))[None, :])
            t = np.clip((line - 0.97) / 0.03, 0.0, 1.0).astype(np.float32)
            t = np.maximum(t, 0.15 * (0.5 + 0.5 * np.tanh(_periodic_noise(rng, n, feat_px, 2.0))))
        detail = 0.07
    rgb = a + (b - a) * t[..., None]
    rgb *= 1.0 + detail * fine[..., None]
    return np.clip(rgb, 0, 255).astype(np.uint8)


# ------------------------------------------------------------------------ geometry


@dataclass(frozen=True)
class _Boxes:
    """Oriented boxes, flattened to arrays for vectorised per-frame work."""

    centres: FloatArray  # (N, 3) NED
    corners: FloatArray  # (N, 8, 3) NED
    face_normals: FloatArray  # (N, 6, 3)
    face_points: FloatArray  # (N, 6, 3) a point on each face
    face_rgb: list[list[RGB]]  # shaded colour per face
    label: list[int]  # ID-buffer value
    owner_gate: NDArray[np.int64]  # gate index or −1


def _box_arrays(centre: FloatArray, rot: FloatArray, half: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    corners = centre + (_SIGNS * half) @ rot.T
    normals = np.array([rot[:, ax] * sg for ax, sg in _FACE_AXIS_SIGN])
    points = centre + normals * np.array([half[ax] for ax, _ in _FACE_AXIS_SIGN])[:, None]
    return corners, normals, points


def _shade(rgb: RGB, normals: FloatArray, style: SceneStyle) -> list[RGB]:
    lam = np.maximum(0.0, normals @ np.asarray(style.sun_dir_ned))
    k = style.ambient + (1.0 - style.ambient) * lam
    return [tuple(int(min(255, round(c * kk))) for c in rgb) for kk in k]  # type: ignore[misc]


def _corridor_distance(points_ne: FloatArray, path_ne: FloatArray) -> FloatArray:
    """Horizontal distance from each point to the polyline through path_ne."""
    a, b = path_ne[:-1], path_ne[1:]
    ab = b - a
    t = np.clip(np.einsum("psk,sk->ps", points_ne[:, None, :] - a[None], ab) / np.maximum(
        np.einsum("sk,sk->s", ab, ab), 1e-9), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points_ne[:, None, :] - closest, axis=-1), axis=1)


def _build_boxes(track: Track, style: SceneStyle, n_distractors: int, rng: np.random.Generator) -> _Boxes:
    cen, cor, nor, pts, rgb, lab, own = [], [], [], [], [], [], []

    def add(centre: FloatArray, rot: FloatArray, half: FloatArray, colour: RGB, label: int, owner: int) -> None:
        c, n, p = _box_arrays(centre, rot, half)
        cen.append(centre), cor.append(c), nor.append(n), pts.append(p)
        rgb.append(_shade(colour, n, style)), lab.append(label), own.append(owner)

    h, o = style.gate_bar_m / 2.0, GATE_OPENING_M / 2.0
    bars = (((0.0, 0.0, -(o + h)), (h, o + 2 * h, h)), ((0.0, 0.0, o + h), (h, o + 2 * h, h)),
            ((0.0, -(o + h), 0.0), (h, h, o)), ((0.0, o + h, 0.0), (h, h, o)))
    for i, gate in enumerate(track.gates):
        k = 1.0 + style.gate_jitter * float(rng.uniform(-1.0, 1.0))
        colour: RGB = tuple(int(min(255, round(c * k))) for c in style.gate_rgb)  # type: ignore[assignment]
        rot = gate.rot_g2n
        for c_g, half in bars:
            add(gate.pos + rot @ np.array(c_g), rot, np.array(half), colour, i + 1, i)
        outer_half = GATE_OUTER_M / 2.0 if style.gate_bar_m == GATE_BAR_M else o + 2 * h
        bottom_d = gate.pos[2] + outer_half
        if style.posts and bottom_d < -0.05:
            for side in (-1.0, 1.0):
                foot = gate.pos + rot @ np.array([0.0, side * (o + h), 0.0])
                centre = np.array([foot[0], foot[1], bottom_d / 2.0])
                add(centre, rot, np.array([0.04, 0.04, -bottom_d / 2.0]), style.post_rgb, OTHER_LABEL, -1)

    if style.occluders > 0.0:  # beside the approach, hiding part of the gate from it
        for gate in track.gates:
            if rng.uniform() >= style.occluders:
                continue
            rot = gate.rot_g2n
            side = 1.0 if rng.uniform() < 0.5 else -1.0
            half = np.array([rng.uniform(0.05, 0.3), rng.uniform(0.1, 0.35), rng.uniform(0.3, 1.0)])
            # its centre 0.55–1.3 m beside the line through the gate's centre: over a side bar as seen on the
            # approach (the referee knows only the gates, so nothing collides with it)
            local = np.array([-rng.uniform(1.0, 3.0), side * rng.uniform(0.55, 1.3), rng.uniform(-0.8, 0.8)])
            colour = _hsv(rng.uniform(), rng.uniform(0.0, 0.9), rng.uniform(0.2, 0.9))
            add(gate.pos + rot @ local, rot, half, colour, OTHER_LABEL, -1)

    path = np.array([track.start.pos[:2]] + [g.pos[:2] for g in track.gates])
    lo, hi = np.array(track.geofence.min_ned_m[:2]), np.array(track.geofence.max_ned_m[:2])
    placed = 0
    for _ in range(40 * n_distractors):
        if placed >= n_distractors:
            break
        pole = bool(rng.uniform() < 0.4)
        half = (np.array([rng.uniform(0.05, 0.15)] * 2 + [rng.uniform(0.75, 3.0)]) if pole else
                np.array([rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.5)]))
        ne = rng.uniform(lo, hi)
        clearance = 3.0 + float(np.hypot(half[0], half[1]))
        if _corridor_distance(ne[None], path)[0] < clearance:
            continue
        colour = (_hsv(rng.uniform(-0.04, 0.04), rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.9))
                  if rng.uniform() < 0.35 else _hsv(rng.uniform(), rng.uniform(0.0, 0.9), rng.uniform(0.2, 0.9)))
        add(np.array([ne[0], ne[1], -half[2]]), rot_z(float(rng.uniform(-math.pi, math.pi))), half, colour,
            OTHER_LABEL, -1)
        placed += 1
    return _Boxes(np.array(cen), np.array(cor), np.array(nor), np.array(pts), rgb, lab, np.array(own, np.int64))


# ------------------------------------------------------------------------ renderer


