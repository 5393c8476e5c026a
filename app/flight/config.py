"""The flight configuration: one TOML file read into frozen dataclasses, checked key by key.

    [link]     MAVSDK connection URL and timeouts
    [camera]   frame source, rate, geometry (field of view or calibration, mount tilt)
    [models]   weights folder, perception backend, switcher file
    [course]   track file (or a built-in name) and laps
    [planner]  which strategy or selector flies, rates
    [mission]  start trigger, climb, time limit, landing
    [safety]   geofence, speed and tilt limits, timeouts, battery
    [log]      flight-log folder, recording

Every key has a default (so a file only names what differs); an unknown key, a value of the wrong
type, or a value out of range is refused with one line naming the key (`ConfigError`), quoting at most a
short excerpt of the value. The file must be a regular file (never a FIFO or a device) of at most 1 MiB,
nested at most 16 levels; `link.url` (and `uds fly --link`) must be a connection URL MAVSDK 4.1 takes
(`check_link_url`), so a mistyped link is a config error, not a lost link. Times are seconds, distances
metres, angles degrees in the file (the file is for people) and radians inside.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, field, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from typing import Any

from app.core.files import UserFileError, excerpt, read_user_file, shown_path
from app.core.pipeline import MAX_VAR_SUM, UNFAMILIAR_NU
from app.core.planners import SELECTORS
from app.core.safety import GeofenceKind
from app.flight.signals import StartTrigger
from firmware_interface.camera_geometry import CameraGeometry, CameraModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef,import-not-found,unused-ignore]

BACKENDS = ("onnx", "torch")
MAX_CONFIG_BYTES = 1 << 20  # like a track file: a flight config is a few hundred bytes
MAX_CONFIG_DEPTH = 16  # tables and arrays inside one another; the deepest key is 3 levels down


class ConfigError(ValueError):
    """A config mistake: one line that names the file and the key."""


def _rng(lo: float, hi: float) -> dict[str, Any]:
    return {"range": (lo, hi)}


def _choice(*options: str) -> dict[str, Any]:
    return {"choices": options}


@dataclass(frozen=True)
class LinkConfig:
    url: str = "udpin://0.0.0.0:14540"  # serial:///dev/ttyTHS1:921600 on the drone
    connect_timeout_s: float = field(default=30.0, metadata=_rng(0.5, 86400.0))  # the service: a day
    health_timeout_s: float = field(default=30.0, metadata=_rng(0.5, 3600.0))
    command_timeout_s: float = field(default=5.0, metadata=_rng(0.5, 60.0))


@dataclass(frozen=True)
class CameraConfig:
    source: str = "0"  # device index, /dev/videoN, GStreamer pipeline, URL or video file
    width_px: int = field(default=200, metadata=_rng(200, 200))  # DroNet's input: every frame is mapped to it
    height_px: int = field(default=200, metadata=_rng(200, 200))
    fps: float = field(default=30.0, metadata=_rng(1.0, 240.0))
    tilt_deg: float = field(default=0.0, metadata=_rng(-10.0, 60.0))  # mount pitch-up tilt
    # The lens: an ideal pinhole of this horizontal field of view at whatever size the frames come, unless a
    # calibration is given (fx, fy, cx, cy in pixels at calib_width_px × calib_height_px, OpenCV's distortion
    # k1, k2, p1, p2, k3; frames of another size scale it). Every frame is mapped to the network's camera.
    hfov_deg: float = field(default=90.0, metadata=_rng(10.0, 170.0))
    fx_px: float = field(default=0.0, metadata=_rng(0.0, 1e5))  # 0: no calibration
    fy_px: float = field(default=0.0, metadata=_rng(0.0, 1e5))
    cx_px: float = field(default=0.0, metadata=_rng(0.0, 1e5))
    cy_px: float = field(default=0.0, metadata=_rng(0.0, 1e5))
    calib_width_px: int = field(default=0, metadata=_rng(0, 20000))
    calib_height_px: int = field(default=0, metadata=_rng(0, 20000))
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0),
                                                           metadata={"ordered": False})
    open_timeout_s: float = field(default=5.0, metadata=_rng(0.5, 60.0))
    wait_s: float = field(default=0.0, metadata=_rng(0.0, 86400.0))  # keep trying to open it this long


@dataclass(frozen=True)
class ModelsConfig:
    weights: str = ""  # a folder with dronet/covnet/switcher files; empty: the weights shipped with UDS
    backend: str = field(default="onnx", metadata=_choice(*BACKENDS))
    threads: int = field(default=1, metadata=_rng(1, 16))
    switcher: str = ""  # a switcher file; empty: the one in `weights`
    provider: str = field(default="cpu", metadata=_choice("cpu", "cuda", "tensorrt"))  # onnxruntime's
    provider_fallback: bool = False  # a provider this onnxruntime lacks: run on the CPU instead of refusing


@dataclass(frozen=True)
class CourseConfig:
    track: str = "paper"  # a .json/.toml track file, or a built-in name (paper, random:SEED)
    laps: int = field(default=1, metadata=_rng(1, 100))


@dataclass(frozen=True)
class PlannerConfig:
    name: str = field(default="uds", metadata=_choice(*SELECTORS))
    use_filter: bool = True
    # unfamiliarity ν_all at or above this: the frame is unfamiliar, its pose unused, the drone holds (1e9: never)
    unfamiliar_nu: float = field(default=UNFAMILIAR_NU, metadata=_rng(1.0, 1e9))
    # σ²_sum (the four variances the flight uses) above this: the measurement is not used (1e9: never)
    max_var_sum: float = field(default=MAX_VAR_SUM, metadata=_rng(0.01, 1e9))
    tick_hz: float = field(default=15.0, metadata=_rng(1.0, 60.0))  # perception + planning
    setpoint_hz: float = field(default=50.0, metadata=_rng(10.0, 250.0))  # setpoint streamer


@dataclass(frozen=True)
class MissionConfig:
    # immediately | file:PATH (starts when PATH exists) | sigusr1 | rc:CHANNEL>PWM (an RC switch; switched
    # back off during the flight: hold, then land) | gcs (MAV_CMD_USER_1 from the ground station)
    start: str = "immediately"
    climb_timeout_s: float = field(default=8.0, metadata=_rng(1.0, 120.0))
    time_limit_s: float = field(default=120.0, metadata=_rng(1.0, 3600.0))  # racing longer than this: land
    finish_hover_s: float = field(default=1.0, metadata=_rng(0.0, 60.0))  # hover after the last gate
    land_timeout_s: float = field(default=30.0, metadata=_rng(1.0, 600.0))  # landing → disarmed, else say so
    disarm_after_s: float = field(default=3.0, metadata=_rng(0.5, 60.0))  # on the ground, still armed: disarm


@dataclass(frozen=True)
class GeofenceConfig:
    kind: GeofenceKind = GeofenceKind.COURSE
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
    # Freshness: telemetry whose values or autopilot timestamps stop advancing this long, or a sample older
    # than telemetry_max_age_s (autopilot clock, latency included): hold, then land.
    telemetry_frozen_s: float = field(default=0.5, metadata=_rng(0.1, 10.0))
    telemetry_max_age_s: float = field(default=0.25, metadata=_rng(0.02, 5.0))
    link_latency_max_s: float = field(default=0.1, metadata=_rng(0.001, 5.0))  # one way: refuse to race above
    # PX4's own offboard-loss failsafe, read before arming: COM_OF_LOSS_T must not exceed this.
    px4_offboard_loss_max_s: float = field(default=1.0, metadata=_rng(0.1, 10.0))
    geofence: GeofenceConfig = GeofenceConfig()


@dataclass(frozen=True)
class LogConfig:
    dir: str = "uds-logs"  # relative paths are relative to the config file
    record: bool = False  # also write a recording folder beside the log (`uds replay` re-runs it)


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


def _finite(number: float) -> bool:
    """Finite as a float: an integer too large for one (TOML allows 4300 digits) is not."""
    try:
        return math.isfinite(number)
    except OverflowError:
        return False


def _check_value(where: str, value: Any, default: Any, meta: Any) -> Any:
    if isinstance(default, Enum):  # written as its value
        options = [m.value for m in type(default)]
        if not isinstance(value, str) or value not in options:
            raise ConfigError(f"{where}: {excerpt(value)} is not one of {', '.join(options)}")
        return type(default)(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {excerpt(value)}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {excerpt(value)}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {excerpt(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer too large for a float
            raise ConfigError(f"{where}: expected a finite number, got {excerpt(value)}") from None
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {excerpt(value)}")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {excerpt(value)}")
    elif isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default) or \
                any(isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v) for v in value):
            raise ConfigError(f"{where}: expected a list of {len(default)} finite numbers, got {excerpt(value)}")
        value = tuple(float(v) for v in value)
        if meta.get("ordered", True) and value[0] >= value[1]:
            raise ConfigError(f"{where}: expected [low, high] with low < high, got {list(value)}")
        return value
    if "range" in meta:
        lo, hi = meta["range"]
        if not lo <= value <= hi:
            raise ConfigError(f"{where}: {excerpt(value)} is out of range [{lo}, {hi}]")
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{where}: {excerpt(value)} is not one of {', '.join(meta['choices'])}")
    return value


def _key(key: str) -> str:
    """A key as a message names it: bare when it looks like one, else a short quoted excerpt."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]{1,40}", key) else excerpt(key)


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {excerpt(table)}")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ConfigError(f"{where}.{_key(key)}: unknown key (known: {', '.join(known)})")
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
    try:
        StartTrigger.parse(start)
    except ValueError as exc:
        raise ConfigError(f"mission.start: {exc}") from None


LINK_FORMS = "udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT, serial:///dev/PATH[:BAUD]"
_NET_URL = re.compile(r"(udpin|udpout|tcpin|tcpout)://([A-Za-z0-9._-]+):([0-9]{1,5})")
_SERIAL_URL = re.compile(r"(serial|serial_flowcontrol)://(/dev/[A-Za-z0-9._/+-]+)(?::([0-9]{1,8}))?")


def check_link_url(url: str, where: str = "link.url") -> None:
    """A MAVSDK connection URL as MAVSDK 4.1 takes it; ConfigError naming `where` otherwise.

    udpin/tcpin listen on HOST:PORT (0.0.0.0: every interface); udpout/tcpout send to HOST:PORT; serial
    (or serial_flowcontrol) opens a device under /dev, at BAUD when given. udp:// and tcp:// are deprecated
    in MAVSDK 4.1 and refused with the replacement."""
    if not url.strip():
        raise ConfigError(f"{where}: empty")
    scheme = url.split("://", 1)[0] if "://" in url else ""
    if scheme in ("udp", "tcp"):
        raise ConfigError(f"{where}: {excerpt(url)}: {scheme}:// is deprecated in MAVSDK 4.1; use "
                          f"{scheme}in://HOST:PORT (listen) or {scheme}out://HOST:PORT (send)")
    if scheme in ("udpin", "udpout", "tcpin", "tcpout") and url.startswith(f"{scheme}://:"):
        raise ConfigError(f"{where}: {excerpt(url)}: HOST required (e.g. {scheme}://"
                          f"{'0.0.0.0' if scheme.endswith('in') else '127.0.0.1'}:14540)")
    net, serial = _NET_URL.fullmatch(url), _SERIAL_URL.fullmatch(url)
    if net is not None:
        mode, host, port = net.group(1), net.group(2), int(net.group(3))
        if not 1 <= port <= 65535:
            raise ConfigError(f"{where}: {excerpt(url)}: port {port} is out of range 1..65535")
        if mode.endswith("out") and host == "0.0.0.0":
            raise ConfigError(f"{where}: {excerpt(url)}: {mode} needs the address to send to, not 0.0.0.0")
        return
    if serial is not None:
        if serial.group(3) is not None and int(serial.group(3)) < 1:
            raise ConfigError(f"{where}: {excerpt(url)}: the baud rate must be a positive integer")
        return
    raise ConfigError(f"{where}: {excerpt(url)} is not a MAVSDK connection URL (expected one of {LINK_FORMS})")


def camera_geometry(c: CameraConfig) -> CameraGeometry:
    """The [camera] table's lens and mount; ConfigError when a calibration is given only in part."""
    cal = (c.fx_px, c.fy_px, c.calib_width_px, c.calib_height_px)
    if not any(cal) and not any(c.dist) and not (c.cx_px or c.cy_px):
        return CameraGeometry(math.radians(c.hfov_deg), math.radians(c.tilt_deg))
    if not all(cal):
        raise ConfigError("camera: a calibration needs fx_px, fy_px, calib_width_px and calib_height_px "
                          "(cx_px, cy_px default to the image centre; dist to none)")
    cx = c.cx_px or (c.calib_width_px - 1) / 2.0
    cy = c.cy_px or (c.calib_height_px - 1) / 2.0
    try:
        model = CameraModel(c.calib_width_px, c.calib_height_px, c.fx_px, c.fy_px, cx, cy, c.dist,
                            math.radians(c.tilt_deg))
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return CameraGeometry(math.radians(c.hfov_deg), math.radians(c.tilt_deg), model)


def parse_config(data: dict[str, Any], base_dir: Path | None = None) -> FlyConfig:
    """A FlyConfig from a parsed TOML document; relative paths resolve against `base_dir`."""
    try:
        cfg: FlyConfig = _build(FlyConfig, data, "")
    except ConfigError as exc:
        raise ConfigError(str(exc).lstrip(".")) from None
    _check_start(cfg.mission.start)
    check_link_url(cfg.link.url)
    camera_geometry(cfg.camera)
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


def _too_deep(data: Any, limit: int) -> bool:
    """Whether tables and arrays nest more than `limit` levels (walked without recursion)."""
    todo: list[tuple[Any, int]] = [(data, 0)]
    while todo:
        value, depth = todo.pop()
        if isinstance(value, (dict, list)):
            if depth > limit:
                return True
            todo.extend((v, depth + 1) for v in (value.values() if isinstance(value, dict) else value))
    return False


def load_config(path: str | Path) -> FlyConfig:
    """Read and check a flight config file; ConfigError (one line, naming the file) on any mistake.

    The file must be a regular file (not a FIFO or a device) of at most MAX_CONFIG_BYTES, valid UTF-8 TOML
    nested at most MAX_CONFIG_DEPTH levels."""
    p = Path(path)
    try:
        raw = read_user_file(p, MAX_CONFIG_BYTES, "flight config")
    except UserFileError as exc:
        raise ConfigError(str(exc)) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except RecursionError:
        raise ConfigError(f"{shown_path(p)}: nested too deeply; not a flight config") from None
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an integer past the digit limit
        detail = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"{shown_path(p)}: not valid TOML: {detail[:120]}") from None
    if _too_deep(data, MAX_CONFIG_DEPTH):
        raise ConfigError(f"{shown_path(p)}: nested more than {MAX_CONFIG_DEPTH} levels deep; not a flight config")
    try:
        return parse_config(data, p.parent)
    except ConfigError as exc:
        raise ConfigError(f"{shown_path(p)}: {exc}") from None


def with_overrides(cfg: FlyConfig, link: str | None = None, camera: str | None = None,
                   weights: str | None = None, log_dir: str | None = None,
                   record: bool | None = None) -> FlyConfig:
    """The command-line overrides of `uds fly` (--link, --camera, --weights, --log-dir, --record)."""
    if link is not None:
        check_link_url(link, "--link")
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
