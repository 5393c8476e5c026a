"""The flight config: the shipped examples load; every class of mistake is one line naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.flight.config import ConfigError, FlyConfig, load_config, parse_config, with_overrides

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", ["uds.toml", "uds-sitl.toml"])
def test_shipped_examples_load(name: str) -> None:
    cfg = load_config(ROOT / "systemd" / name)
    assert isinstance(cfg, FlyConfig)


def test_defaults_and_relative_paths(tmp_path: Path) -> None:
    cfg = parse_config({"course": {"track": "c.json"}, "log": {"dir": "logs"}}, tmp_path)
    assert cfg.course.track == str(tmp_path / "c.json")
    assert cfg.log.dir == str(tmp_path / "logs")
    assert cfg.planner.name == "uds" and cfg.safety.watchdog_s == 0.3
    assert parse_config({"course": {"track": "paper"}}, tmp_path).course.track == "paper"


def test_overrides() -> None:
    cfg = with_overrides(FlyConfig(), link="udpin://127.0.0.1:1", camera="/dev/video2", weights="/w",
                         log_dir="/l", record=True)
    assert (cfg.link.url, cfg.camera.source, cfg.models.weights, cfg.log.dir, cfg.log.record) == \
        ("udpin://127.0.0.1:1", "/dev/video2", "/w", "/l", True)


UNKNOWN = [
    ({"lnk": {}}, "lnk: unknown key"),
    ({"link": {"ur": "x"}}, "link.ur: unknown key"),
    ({"safety": {"geofence": {"radius": 3}}}, "safety.geofence.radius: unknown key"),
]
WRONG_TYPE = [
    ({"link": {"url": 5}}, "link.url: expected a string"),
    ({"camera": {"fps": "30"}}, "camera.fps: expected a number"),
    ({"camera": {"fps": True}}, "camera.fps: expected a number"),
    ({"course": {"laps": 1.5}}, "course.laps: expected an integer"),
    ({"planner": {"use_filter": 1}}, "planner.use_filter: expected true or false"),
    ({"safety": {"geofence": {"north_m": [1]}}}, "safety.geofence.north_m: expected a list of 2"),
    ({"safety": "fast"}, "safety: expected a table"),
]
OUT_OF_RANGE = [
    ({"safety": {"max_speed_m_s": 0.0}}, "safety.max_speed_m_s: 0.0 is out of range"),
    ({"safety": {"watchdog_s": 1e9}}, "safety.watchdog_s"),
    ({"safety": {"max_tilt_deg": float("nan")}}, "safety.max_tilt_deg: expected a finite number"),
    ({"safety": {"max_tilt_deg": float("inf")}}, "safety.max_tilt_deg: expected a finite number"),
    ({"camera": {"width_px": 640}}, "camera.width_px: 640 is out of range"),
    ({"safety": {"geofence": {"north_m": [5, -5]}}}, "low < high"),
    ({"models": {"backend": "tensorrt"}}, "models.backend: 'tensorrt' is not one of onnx, torch"),
    ({"planner": {"name": "fastest"}}, "planner.name: 'fastest' is not one of"),
    ({"mission": {"start": "whenever"}}, "mission.start: 'whenever'"),
    ({"link": {"url": " "}}, "link.url: empty"),
]


@pytest.mark.parametrize(("data", "message"), UNKNOWN + WRONG_TYPE + OUT_OF_RANGE)
def test_mistakes_are_one_line_naming_the_key(data: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    text = str(info.value)
    assert message in text and "\n" not in text


FILES = [
    ("", None, "valid"),
    ("[link\nurl = 1", "not valid TOML", "syntax"),
    (b"\xff\xfe[link]", "not valid TOML", "binary"),
]


@pytest.mark.parametrize(("content", "message", "kind"), FILES, ids=[f[2] for f in FILES])
def test_files(tmp_path: Path, content: str | bytes, message: str | None, kind: str) -> None:
    p = tmp_path / "c.toml"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    if message is None:
        assert load_config(p) == parse_config({}, tmp_path)
        return
    with pytest.raises(ConfigError, match=message) as info:
        load_config(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


def test_camera_geometry_from_the_config() -> None:
    import math

    from app.flight.config import camera_geometry

    plain = camera_geometry(parse_config({"camera": {"hfov_deg": 120, "tilt_deg": 20}}).camera)
    assert plain.calibration is None and plain.hfov_rad == pytest.approx(math.radians(120))
    assert plain.model_for(640, 480).tilt_up_rad == pytest.approx(math.radians(20))
    cal = camera_geometry(parse_config({"camera": {
        "fx_px": 554.0, "fy_px": 556.0, "calib_width_px": 640, "calib_height_px": 480,
        "dist": [-0.12, 0.03, 0.001, -0.0008, 0.0], "tilt_deg": 15}}).camera)
    assert cal.calibration is not None and cal.calibration.cx_px == pytest.approx(319.5)
    assert cal.model_for(640, 480).dist == (-0.12, 0.03, 0.001, -0.0008, 0.0)
    with pytest.raises(ConfigError, match="calibration needs fx_px"):
        parse_config({"camera": {"fx_px": 554.0}})
    with pytest.raises(ConfigError, match="camera.dist"):
        parse_config({"camera": {"dist": [0.1, 0.2]}})
