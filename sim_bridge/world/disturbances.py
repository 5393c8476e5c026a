"""Camera disturbances: episodes drawn per flight, presets, and the mapping from levels to pixels.

The paper varies brightness, contrast and saturation (its noise table: levels
up to ~4 for brightness and contrast, up to ~0.04 for saturation; e.g.
brightness 2.114 / contrast 3.811 / saturation 0.039 and 3.969 / 3.233 / 0.0125
for visibly corrupted frames) and mentions blur. Here a flight carries a
`DisturbanceSchedule`: episodes (onset, duration, `Levels`) plus a baseline
sensor-noise level, drawn from a seed.

Level → pixel mapping (pixel values in 0–255, applied in this order):

1. motion blur (physical, always on): linear kernel along the image-plane flow
   at the image centre, flow = fx·(−ω_y − v_x/Z_ref, ω_x − v_y/Z_ref) px/s with ω, v
   the camera-frame angular rate and velocity (from body via R_b2c) and
   Z_ref = 5 m; length L = |flow| · t_exp, t_exp = 8 ms · (1 + blur). Skipped
   when L < 1 px; capped at 25 % of the image width. Rotation about the optical
   axis and forward motion (zero blur at the centre) are not modelled.
2. exposure e (signed; + over-, − under-exposed): gain 2^(e/2) on every pixel,
   clipped at 255 (e = ±2 → ×2 / ×0.5).
3. saturation s: blend towards the luminance (ITU-R 601 grey) by the fraction
   min(1, 20·s): s = 0.0125 → 25 %, s = 0.039 → 78 %, s ≥ 0.05 → grey.
4. contrast c: pull towards the frame's mean luminance m by 1/(1 + c):
   x ← m + (x − m)/(1 + c); c = 3.8 keeps 21 % of the contrast.
5. brightness b: add 30·b (b = 2.1 → +63, b = 4 → +120), clipped at 255.
6. sensor noise n: zero-mean Gaussian, σ = 6·n, independent per pixel and
   channel (a random window, sign and offset into a fixed N(0, 1) bank, so it
   costs one addition; the rng picks the window).

Steps 3–5 are one affine map per pixel, clipped once.

Presets (`draw_schedule(preset, seed, duration_s)`):
- `none`: no episodes, no baseline noise: frames are unchanged except for the
  physical motion blur (8 ms exposure); at rest they are bit-identical.
- `paper`: an episode every 4–10 s (first onset after 1–5 s), 1–3 s long,
  0.2 s linear ramps. 55 % photometric (each of brightness U(0.5, 4),
  contrast U(0.5, 4), saturation U(0.005, 0.04) with probability 0.7, at least
  one), 15 % exposure ±U(1, 2.5), 15 % blur U(1, 4), 15 % noise U(1, 3);
  baseline noise 0.3 (σ ≈ 1.8).
- `heavy`: an episode every 2–5 s, 2–5 s long (they overlap), each mixing 1–3
  kinds at up to 1.5× the `paper` maxima (brightness/contrast up to 6,
  saturation up to 0.05, exposure ±3.5, blur up to 8, noise up to 5);
  baseline noise 0.6 (σ ≈ 3.6).
Overlapping episodes combine by the
per-channel maximum (exposure: the value of largest magnitude); the baseline
noise adds to the episodes' noise.
How each level moves the image statistics, and how much of a flight each preset disturbs:
sim_bridge/README.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np
from numpy.typing import NDArray

from sim_bridge.world.render import CameraConfig

PRESETS: tuple[str, ...] = ("none", "paper", "heavy")

BASE_EXPOSURE_S = 0.008
BLUR_DEPTH_REF_M = 5.0
MAX_BLUR_FRAC_OF_WIDTH = 0.25
EXPOSURE_GAIN_BASE = 2.0  # gain = 2^(e/2)
SATURATION_PER_LEVEL = 20.0
BRIGHTNESS_PER_LEVEL = 30.0
NOISE_SIGMA_PER_LEVEL = 6.0
RAMP_S = 0.2

ImageRGB = NDArray[np.uint8]


@dataclass(frozen=True)
class Levels:
    """Disturbance levels; 0 = clean. All ≥ 0 except `exposure` (signed: + over, − under)."""

    brightness: float = 0.0
    contrast: float = 0.0
    saturation: float = 0.0
    exposure: float = 0.0
    blur: float = 0.0
    noise: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or (f.name != "exposure" and v < 0.0):
                raise ValueError(f"levels: {f.name} must be finite{'' if f.name == 'exposure' else ' and ≥ 0'}, "
                                 f"got {v}")

    def as_array(self) -> NDArray[np.float64]:
        return np.array([self.brightness, self.contrast, self.saturation, self.exposure, self.blur, self.noise])

    @classmethod
    def from_array(cls, a: NDArray[np.float64]) -> Levels:
        return cls(*(float(v) for v in a))

    @property
    def is_clean(self) -> bool:
        return not np.any(self.as_array())


@dataclass(frozen=True)
class Episode:
    onset_s: float
    duration_s: float
    levels: Levels

    def __post_init__(self) -> None:
        if not (math.isfinite(self.onset_s) and math.isfinite(self.duration_s)) or self.duration_s <= 0.0:
            raise ValueError(f"episode: need finite onset and duration > 0, got {self.onset_s}, {self.duration_s}")


@dataclass(frozen=True)
class DisturbanceSchedule:
    """Episodes of one flight; `levels_at(t)` ramps each in and out linearly over `ramp_s`."""

    episodes: tuple[Episode, ...] = ()
    baseline_noise: float = 0.0
    ramp_s: float = RAMP_S
    preset: str = "custom"

    def __post_init__(self) -> None:
        on = np.array([e.onset_s for e in self.episodes], float)
        dur = np.array([e.duration_s for e in self.episodes], float)
        lv = np.array([e.levels.as_array() for e in self.episodes], float).reshape(-1, 6)
        object.__setattr__(self, "_on", on)
        object.__setattr__(self, "_dur", dur)
        object.__setattr__(self, "_lv", lv)

    def envelope(self, t_s: float) -> NDArray[np.float64]:
        """Weight of each episode at t: linear ramps of min(ramp, duration/2) at both ends."""
        on, dur = self._on, self._dur  # type: ignore[attr-defined]
        ramp = np.minimum(self.ramp_s, dur / 2.0)
        rise = (t_s - on) / np.maximum(ramp, 1e-9)
        fall = (on + dur - t_s) / np.maximum(ramp, 1e-9)
        return np.clip(np.minimum(rise, fall), 0.0, 1.0)

    def levels_at(self, t_s: float) -> Levels:
        lv = self._lv  # type: ignore[attr-defined]
        out = np.zeros(6)
        if len(lv):
            scaled = lv * self.envelope(t_s)[:, None]
            out = scaled.max(axis=0)
            expo = scaled[:, 3]
            out[3] = float(expo[np.argmax(np.abs(expo))])  # signed: the strongest wins
        out[5] += self.baseline_noise
        return Levels.from_array(out)

    def active_at(self, t_s: float) -> bool:
        return bool(np.any(self.envelope(t_s) > 0.0)) if len(self.episodes) else False


# ------------------------------------------------------------------------ presets


@dataclass(frozen=True)
class _PresetSpec:
    onset_gap_s: tuple[float, float]
    first_onset_s: tuple[float, float]
    duration_s: tuple[float, float]
    baseline_noise: float
    kinds_per_episode: tuple[int, int]
    brightness: tuple[float, float]  # uniform ranges of a kind's levels when it is drawn
    contrast: tuple[float, float]
    saturation: tuple[float, float]
    exposure: tuple[float, float]  # magnitude; the sign is drawn
    blur: tuple[float, float]
    noise: tuple[float, float]


_KINDS = ("photometric", "exposure", "blur", "noise")
_KIND_P = (0.55, 0.15, 0.15, 0.15)
_SPECS = {
    "paper": _PresetSpec((4.0, 10.0), (1.0, 5.0), (1.0, 3.0), 0.3, (1, 1),
                         (0.5, 4.0), (0.5, 4.0), (0.005, 0.04), (1.0, 2.5), (1.0, 4.0), (1.0, 3.0)),
    "heavy": _PresetSpec((2.0, 5.0), (0.5, 2.5), (2.0, 5.0), 0.6, (1, 3),
                         (1.0, 6.0), (1.0, 6.0), (0.01, 0.05), (1.5, 3.5), (2.0, 8.0), (2.0, 5.0)),
}


def _draw_levels(rng: np.random.Generator, spec: _PresetSpec) -> Levels:
    n_kinds = int(rng.integers(spec.kinds_per_episode[0], spec.kinds_per_episode[1] + 1))
    kinds = rng.choice(len(_KINDS), size=n_kinds, replace=False, p=_KIND_P)
    v = dict.fromkeys(("brightness", "contrast", "saturation", "exposure", "blur", "noise"), 0.0)
    for kind in (_KINDS[int(i)] for i in kinds):
        if kind == "photometric":
            present = rng.uniform(size=3) < 0.7
            if not present.any():
                present[int(rng.integers(3))] = True
            for name, on in zip(("brightness", "contrast", "saturation"), present, strict=True):
                val = float(rng.uniform(*getattr(spec, name)))
                v[name] = val if on else 0.0
        elif kind == "exposure":
            v["exposure"] = float(rng.choice((-1.0, 1.0)) * rng.uniform(*spec.exposure))
        else:
            v[kind] = float(rng.uniform(*getattr(spec, kind)))
    return Levels(**v)


def draw_schedule(preset: str, seed: int, duration_s: float) -> DisturbanceSchedule:
    """The disturbance schedule of one flight; same (preset, seed, duration) → same schedule."""
    if preset not in PRESETS:
        raise ValueError(f"unknown noise preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    if preset == "none":
        return DisturbanceSchedule((), 0.0, RAMP_S, "none")
    spec = _SPECS[preset]
    rng = np.random.default_rng(np.random.SeedSequence([seed, PRESETS.index(preset)]))
    episodes = []
    t = float(rng.uniform(*spec.first_onset_s))
    while t < duration_s:
        episodes.append(Episode(t, float(rng.uniform(*spec.duration_s)), _draw_levels(rng, spec)))
        t += float(rng.uniform(*spec.onset_gap_s))
    return DisturbanceSchedule(tuple(episodes), spec.baseline_noise, RAMP_S, preset)


# ------------------------------------------------------------------------ pixels


def blur_vector_px(omega_body_rad_s: NDArray[np.float64], vel_body_m_s: NDArray[np.float64],
                   camera: CameraConfig, blur_level: float) -> tuple[float, float]:
    """Image-plane blur displacement (du, dv) in px over one exposure at the image centre."""
    fx, fy, _, _ = camera.intrinsics
    rot_b2c = camera.rot_b2c
    w_c = rot_b2c @ np.asarray(omega_body_rad_s, dtype=float)
    v_c = rot_b2c @ np.asarray(vel_body_m_s, dtype=float)
    t_exp = BASE_EXPOSURE_S * (1.0 + blur_level)
    # Static point P seen by a moving camera: Ṗ = −ω × P − v; at the centre P = (0, 0, Z):
    # u̇ = fx (−ω_y − v_x/Z), v̇ = fy (ω_x − v_y/Z).
    du = fx * (-w_c[1] - v_c[0] / BLUR_DEPTH_REF_M) * t_exp
    dv = fy * (w_c[0] - v_c[1] / BLUR_DEPTH_REF_M) * t_exp
    return float(du), float(dv)


def motion_blur_kernel(du_px: float, dv_px: float) -> NDArray[np.float32]:
    """Normalised line kernel of the displacement (du, dv), centred, bilinear sub-pixel splats."""
    length = math.hypot(du_px, dv_px)
    hx, hy = math.ceil(abs(du_px) / 2.0) + 1, math.ceil(abs(dv_px) / 2.0) + 1
    kern = np.zeros((2 * hy + 1, 2 * hx + 1), np.float32)
    s = np.linspace(-0.5, 0.5, max(2, math.ceil(4.0 * length) + 1))
    xs, ys = hx + s * du_px, hy + s * dv_px
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = (xs - x0).astype(np.float32), (ys - y0).astype(np.float32)
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kern, (y0 + dy, x0 + dx), wgt)
    return kern / kern.sum()


_NOISE_BANK: list[NDArray[np.float32]] = []


def _noise_bank(h: int, w: int) -> NDArray[np.float32]:
    """A fixed N(0, 1) bank, float32, at least 2× the image in each direction (built once)."""
    if not _NOISE_BANK or _NOISE_BANK[0].shape[0] < 2 * h or _NOISE_BANK[0].shape[1] < 2 * w:
        n_h, n_w = max(1024, 2 * h), max(1024, 2 * w)
        _NOISE_BANK[:] = [np.random.default_rng(20240611).standard_normal((n_h, n_w, 3), dtype=np.float32)]
    return _NOISE_BANK[0]


def apply_disturbances(image_rgb: ImageRGB, levels: Levels, omega_body_rad_s: NDArray[np.float64],
                       vel_body_m_s: NDArray[np.float64], camera: CameraConfig,
                       rng: np.random.Generator) -> ImageRGB:
    """The disturbed copy of a clean frame (uint8 RGB); deterministic given rng (3 draws per call)."""
    h, w = image_rgb.shape[:2]
    # Always draw the same numbers so the rng stream does not depend on the levels (paired flights).
    oy, ox, sign = int(rng.integers(0, 1 << 30)), int(rng.integers(0, 1 << 30)), int(rng.integers(0, 2))
    img = image_rgb

    du, dv = blur_vector_px(omega_body_rad_s, vel_body_m_s, camera, levels.blur)
    length = math.hypot(du, dv)
    if length >= 1.0:
        cap = MAX_BLUR_FRAC_OF_WIDTH * w
        if length > cap:
            du, dv = du * cap / length, dv * cap / length
        img = cv2.filter2D(img, -1, motion_blur_kernel(du, dv), borderType=cv2.BORDER_REFLECT)

    if levels.exposure != 0.0:
        gain = EXPOSURE_GAIN_BASE ** (levels.exposure / 2.0)
        img = cv2.convertScaleAbs(img, alpha=gain)  # saturates at 255, like a sensor

    f_sat = min(1.0, SATURATION_PER_LEVEL * levels.saturation)
    k_con = 1.0 / (1.0 + levels.contrast)
    offset = BRIGHTNESS_PER_LEVEL * levels.brightness
    if f_sat > 0.0 or levels.contrast > 0.0 or offset > 0.0:
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        mean = cv2.mean(grey)[0]
        # x ← k_con ((1 − f) x + f grey) + (1 − k_con) mean + offset
        gamma = (1.0 - k_con) * mean + offset
        if f_sat > 0.0:
            img = cv2.addWeighted(img, k_con * (1.0 - f_sat), cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB),
                                  k_con * f_sat, gamma)
        else:
            img = cv2.convertScaleAbs(img, alpha=k_con, beta=gamma)

    sigma = NOISE_SIGMA_PER_LEVEL * levels.noise
    if sigma > 0.0:
        bank = _noise_bank(h, w)
        y0, x0 = oy % (bank.shape[0] - h + 1), ox % (bank.shape[1] - w + 1)
        noise = bank[y0:y0 + h, x0:x0 + w]
        img = cv2.addWeighted(img, 1.0, noise, sigma if sign else -sigma, 0.0, dtype=cv2.CV_8U)

    return img if img is not image_rgb else image_rgb.copy()


def preset_stats(preset: str, n_seeds: int = 200, duration_s: float = 20.0, dt_s: float = 0.05) -> dict[str, float]:
    """Share of time with an active episode, and episodes per flight, over seeds 0..n_seeds-1."""
    active = episodes = 0.0
    ts = np.arange(0.0, duration_s, dt_s)
    for seed in range(n_seeds):
        sched = draw_schedule(preset, seed, duration_s)
        active += float(np.mean([sched.active_at(float(t)) for t in ts]))
        episodes += sum(1 for ep in sched.episodes if ep.onset_s < duration_s)
    return {"disturbed_share": active / n_seeds, "episodes_per_flight": episodes / n_seeds}
