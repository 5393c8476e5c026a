"""Gate courses: the track file format, the built-in `paper` course and a seeded generator.

Track file (JSON or TOML, DESIGN §8):

    {"name": "paper",
     "gates": [{"position_ned_m": [n, e, d], "yaw_rad": y}, ...],   # passage order
     "start": {"position_ned_m": [n, e, 0.0], "yaw_rad": y}}        # on the ground

A gate's frame has its x axis along the direction of passage, y to the right,
z down (like FRD). The opening is a 1.6 m square; the frame bars are 0.15 m
thick (paper §IV-B, DESIGN §3).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.frames import FloatArray, rot_z, wrap_pi

try:  # Python ≥ 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - 3.10
    import tomli as tomllib  # type: ignore[no-redef]

GATE_OPENING_M = 1.6
GATE_BAR_M = 0.15
GATE_OUTER_M = GATE_OPENING_M + 2 * GATE_BAR_M
MIN_GATE_HEIGHT_M = 1.0  # the bottom bar (0.95 m below the centre) stays above ground


class TrackError(ValueError):
    """A track file or name that cannot be used; the message names the bad field."""


@dataclass(frozen=True)
class Gate:
    position_ned_m: tuple[float, float, float]
    yaw_rad: float

    @property
    def pos(self) -> FloatArray:
        return np.asarray(self.position_ned_m, dtype=float)

    @property
    def rot_g2n(self) -> FloatArray:
        """Gate frame → NED (gates stand upright: yaw only)."""
        return rot_z(self.yaw_rad)

    @property
    def normal_ned(self) -> FloatArray:
        """Unit direction of passage."""
        return np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])


@dataclass(frozen=True)
class StartPose:
    position_ned_m: tuple[float, float, float]
    yaw_rad: float

    @property
    def pos(self) -> FloatArray:
        return np.asarray(self.position_ned_m, dtype=float)


@dataclass(frozen=True)
class Geofence:
    """Axis-aligned NED box; leaving it ends the flight with `geofence`."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]

    def contains(self, pos_ned_m: FloatArray) -> bool:
        lo, hi = self.min_ned_m, self.max_ned_m
        return all(lo[k] <= float(pos_ned_m[k]) <= hi[k] for k in range(3))


@dataclass(frozen=True)
class Track:
    name: str
    gates: tuple[Gate, ...]
    start: StartPose
    geofence: Geofence = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.geofence is None:
            object.__setattr__(self, "geofence", default_geofence(self.gates, self.start))

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "gates": [{"position_ned_m": list(g.position_ned_m), "yaw_rad": g.yaw_rad} for g in self.gates],
            "start": {"position_ned_m": list(self.start.position_ned_m), "yaw_rad": self.start.yaw_rad},
        }

    def lap_length_m(self) -> float:
        """Polyline length from the first gate to the last."""
        pts = np.array([g.pos for g in self.gates])
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def default_geofence(gates: tuple[Gate, ...], start: StartPose, margin_m: float = 8.0,
                     ceiling_m: float = 12.0) -> Geofence:
    pts = np.array([g.pos for g in gates] + [start.pos])
    lo = pts.min(axis=0) - margin_m
    hi = pts.max(axis=0) + margin_m
    return Geofence((float(lo[0]), float(lo[1]), -ceiling_m), (float(hi[0]), float(hi[1]), 1.0))


# ---------------------------------------------------------------------------- parsing


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TrackError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _vec3(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise TrackError(f"{where}: expected [n, e, d] (3 numbers), got {value!r}")
    n, e, d = (_number(v, f"{where}[{i}]") for i, v in enumerate(value))
    return (n, e, d)


def _pose(obj: Any, where: str) -> tuple[tuple[float, float, float], float]:
    if not isinstance(obj, dict):
        raise TrackError(f"{where}: expected an object with position_ned_m and yaw_rad")
    for key in ("position_ned_m", "yaw_rad"):
        if key not in obj:
            raise TrackError(f"{where}.{key}: missing")
    return _vec3(obj["position_ned_m"], f"{where}.position_ned_m"), _number(obj["yaw_rad"], f"{where}.yaw_rad")


def track_from_dict(data: Any, source: str = "track") -> Track:
    if not isinstance(data, dict):
        raise TrackError(f"{source}: expected an object at the top level")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise TrackError(f"{source}: name: expected a non-empty string")
    gates_raw = data.get("gates")
    if not isinstance(gates_raw, list) or len(gates_raw) == 0:
        raise TrackError(f"{source}: gates: expected a non-empty list")
    gates = []
    for i, g in enumerate(gates_raw):
        pos, yaw = _pose(g, f"{source}: gates[{i}]")
        if pos[2] > -MIN_GATE_HEIGHT_M:
            raise TrackError(f"{source}: gates[{i}].position_ned_m[2]: the gate centre must be at least "
                             f"{MIN_GATE_HEIGHT_M} m above ground (d ≤ -{MIN_GATE_HEIGHT_M}), got {pos[2]}")
        gates.append(Gate(pos, yaw))
    if "start" not in data:
        raise TrackError(f"{source}: start: missing")
    spos, syaw = _pose(data["start"], f"{source}: start")
    if abs(spos[2]) > 1e-6:
        raise TrackError(f"{source}: start.position_ned_m[2]: the start is on the ground (d = 0), got {spos[2]}")
    return Track(name=name, gates=tuple(gates), start=StartPose(spos, syaw))


def load_track(name_or_path: str | Path) -> Track:
    """A built-in name (`paper`, `random:SEED`) or a .json/.toml file."""
    text = str(name_or_path)
    if text in BUILTIN_TRACKS:
        return BUILTIN_TRACKS[text]()
    if text.startswith("random:"):
        seed_txt = text.split(":", 1)[1]
        if not seed_txt.isdigit():
            raise TrackError(f"track {text!r}: expected random:SEED with a non-negative integer seed")
        return random_track(int(seed_txt))
    path = Path(text)
    if not path.exists():
        known = ", ".join(sorted(BUILTIN_TRACKS))
        raise TrackError(f"track {text!r}: no such file, and not a built-in ({known}, random:SEED)")
    is_toml = path.suffix.lower() == ".toml"
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode()) if is_toml else json.loads(raw)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TrackError(f"{path}: not valid {'TOML' if is_toml else 'JSON'}: {exc}") from None
    return track_from_dict(data, str(path))


def save_track(track: Track, path: str | Path) -> None:
    Path(path).write_text(json.dumps(track.to_dict(), indent=2) + "\n")


# ---------------------------------------------------------------------------- courses


def paper_track() -> Track:
    """Seven gates, 35 m from the first gate to the last: ~20 s at the paper's ~1.8 m/s."""
    gates = (
        Gate((6.0, 0.0, -2.0), 0.0),
        Gate((11.0, 3.0, -2.5), 0.96),
        Gate((12.0, 9.0, -2.0), 1.87),
        Gate((8.0, 13.0, -1.8), 2.83),
        Gate((2.0, 12.0, -2.5), -2.55),
        Gate((-1.0, 7.0, -2.2), -1.66),
        Gate((1.0, 2.0, -2.0), -1.19),
    )
    return Track("paper", gates, StartPose((0.0, 0.0, 0.0), 0.0))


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


BUILTIN_TRACKS = {"paper": paper_track}
