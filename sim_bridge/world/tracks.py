"""Gate courses for the simulator: the flight program's track format (`app.flight.course`), plus the seeded
generator of random courses and the `random:SEED` name.

Track file (JSON or TOML):

    {"name": "paper",
     "gates": [{"position_ned_m": [n, e, d], "yaw_rad": y}, ...],   # passage order
     "start": {"position_ned_m": [n, e, 0.0], "yaw_rad": y}}        # on the ground
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.core.frames import wrap_pi
from app.flight.course import (  # noqa: F401 - the format, re-exported for the simulator's modules
    BUILTIN_COURSES,
    GATE_BAR_M,
    GATE_OPENING_M,
    GATE_OUTER_M,
    MAX_GATES,
    Gate,
    Geofence,
    StartPose,
    Track,
    TrackError,
    _short,
    default_geofence,
    load_course,
    paper_track,
    save_track,
    track_from_dict,
)

MAX_RANDOM_SEED = 2**64 - 1
BUILTIN_TRACKS = BUILTIN_COURSES



@dataclass(frozen=True)
class CourseLimits:
    """Bounds that keep a random course flyable."""

    n_gates: tuple[int, int] = (6, 8)
    spacing_m: tuple[float, float] = (4.5, 8.0)
    turn_rad: float = math.radians(60.0)
    height_m: tuple[float, float] = (1.5, 3.5)
    height_step_m: float = 0.8
    gate_yaw_jitter_rad: float = math.radians(15.0)
    min_separation_m: float = 3.5
    first_gate_m: tuple[float, float] = (5.0, 7.0)


def random_track(seed: int, limits: CourseLimits = CourseLimits()) -> Track:
    """A feasible random course: bounded spacing, turn angles and height changes."""
    rng = np.random.default_rng(seed)
    for _attempt in range(200):
        n = int(rng.integers(limits.n_gates[0], limits.n_gates[1] + 1))
        heading = 0.0
        first = float(rng.uniform(*limits.first_gate_m))
        height = float(rng.uniform(*limits.height_m))
        pts = [np.array([first, 0.0, -height])]
        headings = [0.0]
        for _ in range(n - 1):
            heading += float(rng.uniform(-limits.turn_rad, limits.turn_rad))
            step = float(rng.uniform(*limits.spacing_m))
            height = float(np.clip(height + rng.uniform(-limits.height_step_m, limits.height_step_m),
                                   *limits.height_m))
            prev = pts[-1]
            pts.append(np.array([prev[0] + step * math.cos(heading), prev[1] + step * math.sin(heading),
                                 -height]))
            headings.append(heading)
        arr = np.array(pts)
        dists = np.linalg.norm(arr[:, None, :2] - arr[None, :, :2], axis=-1)
        np.fill_diagonal(dists, np.inf)
        # Start (origin) must also keep clear of every gate except approaching the first.
        if dists.min() < limits.min_separation_m or np.min(np.linalg.norm(arr[1:, :2], axis=1)) < 3.0:
            continue
        gates = []
        for i, p in enumerate(pts):
            # Gate faces the mean of the incoming and outgoing headings, plus a little jitter.
            h_in = headings[i]
            h_out = headings[i + 1] if i + 1 < n else h_in
            yaw = h_in + 0.5 * float(wrap_pi(h_out - h_in))
            yaw += float(rng.uniform(-limits.gate_yaw_jitter_rad, limits.gate_yaw_jitter_rad))
            gates.append(Gate((float(p[0]), float(p[1]), float(p[2])), float(wrap_pi(yaw))))
        return Track(f"random:{seed}", tuple(gates), StartPose((0.0, 0.0, 0.0), 0.0))
    raise RuntimeError(f"could not draw a feasible course for seed {seed}")  # pragma: no cover




def load_track(name_or_path: str | Path) -> Track:
    """A built-in name (`paper`, `random:SEED`) or a .json/.toml file."""
    text = str(name_or_path)
    if text.startswith("random:"):
        seed_txt = text.split(":", 1)[1]
        if not (seed_txt.isascii() and seed_txt.isdigit()) or len(seed_txt) > 20 or int(seed_txt) > MAX_RANDOM_SEED:
            raise TrackError(f"track {_short(text)}: expected random:SEED with an integer seed 0..{MAX_RANDOM_SEED}")
        return random_track(int(seed_txt))
    return load_course(text, other_names="random:SEED")


PRIOR_SIGMA_NE_M = 0.5
PRIOR_SIGMA_D_M = 0.2
PRIOR_SIGMA_YAW_RAD = math.radians(5.0)


def approximate_gates(track: Track, seed: int) -> list[tuple[np.ndarray, float]]:
    """The organisers' approximate gate positions: truth + N(0, 0.5 m) north/east, N(0, 0.2 m) down, N(0, 5°) yaw.

    The pipeline uses them only as the filter's prior and to turn toward an unseen gate.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    out = []
    for g in track.gates:
        off = rng.normal(0.0, [PRIOR_SIGMA_NE_M, PRIOR_SIGMA_NE_M, PRIOR_SIGMA_D_M])
        out.append((g.pos + off, float(g.yaw_rad + rng.normal(0.0, PRIOR_SIGMA_YAW_RAD))))
    return out
