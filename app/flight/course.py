"""The course as the flight program knows it: the track file format and the built-in `paper` course.

Track file (JSON or TOML):

    {"name": "paper",
     "gates": [{"position_ned_m": [n, e, d], "yaw_rad": y}, ...],   # passage order
     "start": {"position_ned_m": [n, e, 0.0], "yaw_rad": y}}        # on the ground

Positions are local NED metres from the take-off point (PX4's LOCAL_POSITION_NED origin). A gate's frame
has its x axis along the direction of passage, y to the right, z down (like FRD). The opening is a 1.6 m
square; the frame bars are 0.15 m thick (paper §IV-B). Every number must be finite and within ±10 km; a
mistake is one line naming the file and the key (`TrackError`).
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.core.files import UserFileError, read_user_file
from app.core.frames import FloatArray, rot_z

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef,import-not-found,unused-ignore]

GATE_OPENING_M = 1.6
GATE_BAR_M = 0.15
GATE_OUTER_M = GATE_OPENING_M + 2 * GATE_BAR_M
MIN_GATE_HEIGHT_M = 1.0  # the bottom bar (0.95 m below the centre) stays above ground

MAX_COORD_M = 10_000.0  # every position coordinate within ±10 km of home
MAX_YAW_RAD = 2 * math.pi  # radians; a larger magnitude is almost always degrees by mistake
MAX_GATES = 1000
MAX_NAME_CHARS = 200
MAX_TRACK_FILE_BYTES = 1 << 20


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


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def _number(value: Any, where: str, limit: float, unit: str) -> float:
    """A finite number within ±limit; an int too large for a float counts as out of range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrackError(f"{where}: expected a number, got {_short(value)}")
    try:
        x = float(value)
    except OverflowError:
        raise TrackError(f"{where}: number too large (limit ±{limit:g} {unit})") from None
    if not math.isfinite(x):
        raise TrackError(f"{where}: expected a finite number, got {x!r}")
    if abs(x) > limit:
        raise TrackError(f"{where}: {x:g} is out of range (limit ±{limit:g} {unit})")
    return x


def _vec3(value: Any, where: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise TrackError(f"{where}: expected [n, e, d] (3 numbers), got {_short(value)}")
    n, e, d = (_number(v, f"{where}[{i}]", MAX_COORD_M, "m") for i, v in enumerate(value))
    return (n, e, d)


def _pose(obj: Any, where: str) -> tuple[tuple[float, float, float], float]:
    if not isinstance(obj, dict):
        raise TrackError(f"{where}: expected an object with position_ned_m and yaw_rad")
    for key in ("position_ned_m", "yaw_rad"):
        if key not in obj:
            raise TrackError(f"{where}.{key}: missing")
    return (_vec3(obj["position_ned_m"], f"{where}.position_ned_m"),
            _number(obj["yaw_rad"], f"{where}.yaw_rad", MAX_YAW_RAD, "rad"))


def track_from_dict(data: Any, source: str = "track") -> Track:
    if not isinstance(data, dict):
        raise TrackError(f"{source}: expected an object at the top level")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name or len(name) > MAX_NAME_CHARS or not name.isprintable():
        raise TrackError(f"{source}: name: expected a non-empty printable string of at most "
                         f"{MAX_NAME_CHARS} characters")
    gates_raw = data.get("gates")
    if not isinstance(gates_raw, list) or len(gates_raw) == 0:
        raise TrackError(f"{source}: gates: expected a non-empty list")
    if len(gates_raw) > MAX_GATES:
        raise TrackError(f"{source}: gates: {len(gates_raw)} gates, at most {MAX_GATES}")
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


BUILTIN_COURSES = {"paper": paper_track}

Course = Track  # the flight program's name for it


def load_course(name_or_path: str | Path, other_names: str = "") -> Track:
    """A built-in name (`paper`) or a .json/.toml file; `other_names` lists more names the caller takes
    (for the not-found message)."""
    text = str(name_or_path)
    if text in BUILTIN_COURSES:
        return BUILTIN_COURSES[text]()
    path = Path(text)
    known = ", ".join(sorted(BUILTIN_COURSES) + ([other_names] if other_names else []))
    try:
        if not path.exists():
            raise TrackError(f"track {_short(text)}: no such file, and not a built-in ({known})")
    except OSError as exc:
        raise TrackError(f"track {_short(text)}: cannot read: {exc.strerror or exc}") from None
    try:
        raw = read_user_file(path, MAX_TRACK_FILE_BYTES, "track file")  # never a FIFO, a device or 1 GB
    except UserFileError as exc:
        raise TrackError(f"track {exc}") from None
    is_toml = path.suffix.lower() == ".toml"
    try:
        data = tomllib.loads(raw.decode()) if is_toml else json.loads(raw)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TrackError(f"{path}: not valid {'TOML' if is_toml else 'JSON'}: {detail}") from None
    except RecursionError:
        raise TrackError(f"{path}: nested too deeply; not a track file") from None
    return track_from_dict(data, str(path))
