"""The flight configuration: one TOML file read into frozen dataclasses, checked key by key.

    [link]     MAVSDK connection URL and timeouts
    [camera]   frame source, size, rate, mount tilt
    [models]   weights folder, perception backend, switcher file
    [course]   track file (or a built-in name) and laps
    [planner]  which strategy or selector flies, rates
    [mission]  start trigger, climb, time limit, landing
    [safety]   geofence, speed and tilt limits, timeouts, battery
    [log]      flight-log folder, video recording

Every key has a default (so a file only names what differs); an unknown key, a value of the wrong
type, or a value out of range is refused with one line naming the key (`ConfigError`). Times are
seconds, distances metres, angles degrees in the file (the file is for people) and radians inside.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef,import-not-found,unused-ignore]

SELECTORS = ("uds", "uds-dwell", "uds-hyst", "threshold", "min-vel", "min-acc", "min-jerk", "min-jerk-stop", "ruckig")
BACKENDS = ("onnx", "torch")
GEOFENCE_KINDS = ("course", "box", "cylinder")


class ConfigError(ValueError):
    """A config mistake: one line that names the file and the key."""


def _rng(lo: float, hi: float) -> dict[str, Any]:
    return {"range": (lo, hi)}


def _choice(*options: str) -> dict[str, Any]:
    return {"choices": options}


@dataclass(frozen=True)
class LinkConfig:
    url: str = "udpin://0.0.0.0:14540"  # serial:///dev/ttyTHS1:921600 on the drone
    connect_timeout_s: float = field(default=30.0, metadata=_rng(0.5, 3600.0))
    health_timeout_s: float = field(default=30.0, metadata=_rng(0.5, 3600.0))
    command_timeout_s: float = field(default=5.0, metadata=_rng(0.5, 60.0))


@dataclass(frozen=True)
class CameraConfig:
    source: str = "0"  # device index, /dev/videoN, GStreamer pipeline, URL or video file
    width_px: int = field(default=200, metadata=_rng(200, 200))  # DroNet's input; other sizes are resized
    height_px: int = field(default=200, metadata=_rng(200, 200))
    fps: float = field(default=30.0, metadata=_rng(1.0, 240.0))
    tilt_deg: float = field(default=0.0, metadata=_rng(-10.0, 60.0))  # mount pitch-up tilt
    open_timeout_s: float = field(default=5.0, metadata=_rng(0.5, 60.0))


@dataclass(frozen=True)
class ModelsConfig:
    weights: str = ""  # a folder with dronet/covnet/switcher files; empty: the weights shipped with UDS
    backend: str = field(default="onnx", metadata=_choice(*BACKENDS))
    threads: int = field(default=1, metadata=_rng(1, 16))
    switcher: str = ""  # a switcher file; empty: the one in `weights`


@dataclass(frozen=True)
class CourseConfig:
    track: str = "paper"  # a .json/.toml track file, or a built-in name (paper, random:SEED)
    laps: int = field(default=1, metadata=_rng(1, 100))


@dataclass(frozen=True)
class PlannerConfig:
    name: str = field(default="uds", metadata=_choice(*SELECTORS))
    use_filter: bool = True
    tick_hz: float = field(default=15.0, metadata=_rng(1.0, 60.0))  # perception + planning
    setpoint_hz: float = field(default=50.0, metadata=_rng(10.0, 250.0))  # setpoint streamer


@dataclass(frozen=True)
class MissionConfig:
    start: str = "immediately"  # immediately | file:PATH (starts when PATH exists) | sigusr1
    climb_timeout_s: float = field(default=8.0, metadata=_rng(1.0, 120.0))
    time_limit_s: float = field(default=120.0, metadata=_rng(1.0, 3600.0))  # racing longer than this: land
    finish_hover_s: float = field(default=1.0, metadata=_rng(0.0, 60.0))  # hover after the last gate
    land_timeout_s: float = field(default=30.0, metadata=_rng(1.0, 600.0))  # landing → disarmed


@dataclass(frozen=True)
class GeofenceConfig:
    kind: str = field(default="course", metadata=_choice(*GEOFENCE_KINDS))
    margin_m: float = field(default=5.0, metadata=_rng(0.5, 1000.0))  # course: around the gates and start
    north_m: tuple[float, float] = (-50.0, 50.0)  # box: NED limits relative to home
    east_m: tuple[float, float] = (-50.0, 50.0)
    radius_m: float = field(default=50.0, metadata=_rng(1.0, 10000.0))  # cylinder around home
    alt_max_m: float = field(default=15.0, metadata=_rng(0.5, 1000.0))  # above home (box, cylinder)


@dataclass(frozen=True)
class SafetyConfig:
    max_speed_m_s: float = field(default=8.0, metadata=_rng(0.1, 40.0))
    max_tilt_deg: float = field(default=40.0, metadata=_rng(5.0, 80.0))
    watchdog_s: float = field(default=0.3, metadata=_rng(0.05, 5.0))  # streamer/perception stall → hold
    camera_loss_s: float = field(default=0.5, metadata=_rng(0.05, 30.0))  # no frame this long: safe hover
    land_after_loss_s: float = field(default=3.0, metadata=_rng(0.1, 120.0))  # lost this long: hold, land
    link_loss_s: float = field(default=1.0, metadata=_rng(0.1, 30.0))  # no telemetry this long: link lost
    hold_before_land_s: float = field(default=2.0, metadata=_rng(0.0, 60.0))  # after a fault: hold, then land
    battery_land_pct: float = field(default=20.0, metadata=_rng(0.0, 100.0))
    geofence: GeofenceConfig = GeofenceConfig()


@dataclass(frozen=True)
class LogConfig:
    dir: str = "uds-logs"  # relative paths are relative to the config file
    record: bool = False  # also write the camera frames to an MP4 beside the log


@dataclass(frozen=True)
class FlyConfig:
    link: LinkConfig = LinkConfig()
    camera: CameraConfig = CameraConfig()
    models: ModelsConfig = ModelsConfig()
    course: CourseConfig = CourseConfig()
    planner: PlannerConfig = PlannerConfig()
    mission: MissionConfig = MissionConfig()
    safety: SafetyConfig = SafetyConfig()
    log: LogConfig = LogConfig()


def _check_value(where: str, value: Any, default: Any, meta: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
    elif isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default) or \
                any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value):
            raise ConfigError(f"{where}: expected a list of {len(default)} finite numbers, got {value!r}")
        value = tuple(float(v) for v in value)
        if value[0] >= value[1]:
            raise ConfigError(f"{where}: expected [low, high] with low < high, got {list(value)}")
        return value
    if "range" in meta:
        lo, hi = meta["range"]
        if not lo <= value <= hi:
            raise ConfigError(f"{where}: {value!r} is out of range [{lo}, {hi}]")
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(meta['choices'])}")
    return value


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(known)})")
    defaults = cls()
    values: dict[str, Any] = {}
    for key, value in table.items():
        f = known[key]
        default = getattr(defaults, key)
        name = f"{where}.{key}" if where else key
        if is_dataclass(default):
            values[key] = _build(type(default), value, name)
        else:
            values[key] = _check_value(name, value, default, f.metadata)
    return cls(**values)


def _check_start(start: str) -> None:
    if start in ("immediately", "sigusr1") or (start.startswith("file:") and len(start) > 5):
        return
    raise ConfigError(f"mission.start: {start!r} is not one of immediately, sigusr1, file:PATH")


def parse_config(data: dict[str, Any], base_dir: Path | None = None) -> FlyConfig:
    """A FlyConfig from a parsed TOML document; relative paths resolve against `base_dir`."""
    try:
        cfg: FlyConfig = _build(FlyConfig, data, "")
    except ConfigError as exc:
        raise ConfigError(str(exc).lstrip(".")) from None
    _check_start(cfg.mission.start)
    if not cfg.link.url.strip():
        raise ConfigError("link.url: empty")
    if base_dir is not None:
        def rel(p: str) -> str:
            return str(base_dir / p) if p and not Path(p).is_absolute() and "://" not in p else p

        track = cfg.course.track
        if track.endswith((".json", ".toml")):
            cfg = replace(cfg, course=replace(cfg.course, track=rel(track)))
        cfg = replace(cfg, log=replace(cfg.log, dir=rel(cfg.log.dir)),
                      models=replace(cfg.models, weights=rel(cfg.models.weights),
                                     switcher=rel(cfg.models.switcher)))
    return cfg


def load_config(path: str | Path) -> FlyConfig:
    """Read and check a flight config file; ConfigError (one line, naming the file) on any mistake."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    try:
        return parse_config(data, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def with_overrides(cfg: FlyConfig, link: str | None = None, camera: str | None = None,
                   weights: str | None = None, log_dir: str | None = None,
                   record: bool | None = None) -> FlyConfig:
    """The command-line overrides of `uds fly` (--link, --camera, --weights, --log-dir, --record)."""
    if link is not None:
        cfg = replace(cfg, link=replace(cfg.link, url=link))
    if camera is not None:
        cfg = replace(cfg, camera=replace(cfg.camera, source=camera))
    if weights is not None:
        cfg = replace(cfg, models=replace(cfg.models, weights=weights))
    if log_dir is not None:
        cfg = replace(cfg, log=replace(cfg.log, dir=log_dir))
    if record is not None:
        cfg = replace(cfg, log=replace(cfg.log, record=record))
    return cfg
