"""A short rendered video for trying `uds dry-run`: a scripted fly-through of a course, with one disturbance
episode whose times are known.

The camera flies the course's gates in order at about 3 m/s with a gentle wobble, rendered by the
simulator's camera (200×200, or any size asked for), and one disturbance episode from
`episode_onset_s` for `episode_s` seconds (ramped in and out over 0.2 s), by default one of the paper's
photometric corruptions. Written with OpenCV's MJPG codec
(any OpenCV reads it back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app.core.frames import FloatArray, euler_to_rot
from app.core.results import Result
from sim_bridge.world.disturbances import DisturbanceSchedule, Episode, Levels, apply_disturbances
from sim_bridge.world.render import CameraConfig, Renderer
from sim_bridge.world.tracks import Track, load_track

# One of the paper's visibly corrupted frames (its noise table: brightness 2.114, contrast 3.811,
# saturation 0.039).
EPISODE_LEVELS = Levels(brightness=2.114, contrast=3.811, saturation=0.039)


@dataclass(frozen=True)
class Clip(Result):
    path: str
    frames: int
    fps: float
    width_px: int
    height_px: int
    episode_onset_s: float
    episode_end_s: float
    track: str
    seed: int
    true_range_m: tuple[float, ...] = ()  # per frame: the camera's distance to the gate it flies to

def _pose(pts: FloatArray, s_cum: FloatArray, t_s: float, speed_m_s: float) -> tuple[FloatArray, FloatArray,
                                                                                      int, FloatArray]:
    seg = np.diff(s_cum)
    s = min(speed_m_s * t_s, float(s_cum[-1]) - 1e-6)
    k = min(int(np.searchsorted(s_cum, s, side="right") - 1), len(seg) - 1)
    d = (pts[k + 1] - pts[k]) / max(float(seg[k]), 1e-9)
    pos = pts[k] + d * (s - s_cum[k])
    yaw = math.atan2(d[1], d[0]) + 0.12 * math.sin(0.7 * t_s)
    roll, pitch = 0.1 * math.sin(1.3 * t_s), -0.1 + 0.05 * math.sin(0.9 * t_s)
    omega = np.array([0.13 * math.cos(1.3 * t_s), 0.045 * math.cos(0.9 * t_s), 0.084 * math.cos(0.7 * t_s)])
    return pos, euler_to_rot(roll, pitch, yaw), k, omega


def render_clip(out: Path, seconds: float = 10.0, fps: float = 30.0, seed: int = 0, track: str = "paper",
                episode_onset_s: float = 4.0, episode_s: float = 2.5, size_px: tuple[int, int] = (200, 200),
                speed_m_s: float = 3.0, hover_m: float | None = None, levels: Levels = EPISODE_LEVELS) -> Clip:
    """Write the clip to `out` (.avi or .mp4, MJPG) and say where its episode is. `hover_m`: instead of
    flying the course, hover (wobbling) this far before its first gate, so every frame sees the gate at
    the same range and only the episode changes them."""
    course: Track = load_track(track)
    pts = np.array([course.start.pos + np.array([0.0, 0.0, -1.5])] + [g.pos for g in course.gates])
    if hover_m is not None:
        g = course.gates[0]
        normal = np.array([math.cos(g.yaw_rad), math.sin(g.yaw_rad), 0.0])
        pts, speed_m_s = np.array([g.pos - hover_m * normal, g.pos - (hover_m - 1e-3) * normal]), 0.0
    s_cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    w, h = size_px
    camera = CameraConfig(width_px=w, height_px=h)
    renderer = Renderer(course, camera, seed=seed)
    schedule = DisturbanceSchedule((Episode(episode_onset_s, episode_s, levels),))
    rng = np.random.default_rng(seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    if not writer.isOpened():
        raise OSError(f"{out}: OpenCV cannot write an MJPG video there")
    n = int(round(seconds * fps))
    ranges: list[float] = []
    try:
        for i in range(n):
            t = i / fps
            pos, rot, nxt, omega = _pose(pts, s_cum, t, speed_m_s)
            ranges.append(round(float(np.linalg.norm(course.gates[min(nxt, len(course.gates) - 1)].pos - pos)), 4))
            img = renderer.render(pos, rot, min(nxt, len(course.gates) - 1), with_visibility=False).image_rgb
            img = apply_disturbances(img, schedule.levels_at(t), omega, np.array([speed_m_s, 0.0, 0.0]), camera, rng)
            writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return Clip(str(out), n, fps, w, h, episode_onset_s, episode_onset_s + episode_s, course.name, seed,
                tuple(ranges))
