"""Track files, the built-in course and the random generator."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.world.tracks import CourseLimits, TrackError, load_track, paper_track, random_track, save_track


def test_paper_course_shape() -> None:
    t = paper_track()
    assert 6 <= len(t.gates) <= 8
    assert 34.0 <= t.lap_length_m() <= 40.0
    assert t.start.position_ned_m[2] == 0.0


def test_round_trip_json(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    save_track(paper_track(), path)
    assert load_track(path) == paper_track()


def test_toml_track(tmp_path: Path) -> None:
    path = tmp_path / "t.toml"
    path.write_text('name = "two"\n[start]\nposition_ned_m = [0.0, 0.0, 0.0]\nyaw_rad = 0.0\n'
                    '[[gates]]\nposition_ned_m = [5.0, 0.0, -2.0]\nyaw_rad = 0.0\n'
                    '[[gates]]\nposition_ned_m = [10.0, 2.0, -2.0]\nyaw_rad = 0.3\n')
    t = load_track(path)
    assert t.name == "two" and len(t.gates) == 2


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d["gates"][2].pop("yaw_rad"), "gates[2].yaw_rad"),
        (lambda d: d["gates"][1].__setitem__("position_ned_m", [1, 2]), "gates[1].position_ned_m"),
        (lambda d: d["gates"][0].__setitem__("position_ned_m", [1, 2, "x"]), "gates[0].position_ned_m[2]"),
        (lambda d: d.pop("start"), "start"),
        (lambda d: d.__setitem__("gates", []), "gates"),
        (lambda d: d["start"].__setitem__("position_ned_m", [0, 0, -3]), "start.position_ned_m[2]"),
        (lambda d: d["gates"][3].__setitem__("position_ned_m", [1, 2, 1.0]), "gates[3].position_ned_m[2]"),
    ],
)
def test_bad_field_is_named(tmp_path: Path, mutate, field: str) -> None:
    data = paper_track().to_dict()
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(TrackError) as err:
        load_track(path)
    assert field in str(err.value)
    assert "\n" not in str(err.value)


def test_not_json_and_missing(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text("{gates: nope")
    with pytest.raises(TrackError, match="not valid JSON"):
        load_track(path)
    with pytest.raises(TrackError, match="no such file"):
        load_track(tmp_path / "missing.json")


@pytest.mark.parametrize("seed", range(25))
def test_random_courses_respect_limits(seed: int) -> None:
    lim = CourseLimits()
    t = random_track(seed, lim)
    pts = np.array([g.pos for g in t.gates])
    assert lim.n_gates[0] <= len(pts) <= lim.n_gates[1]
    spacing = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(spacing >= lim.spacing_m[0] - 1e-9) and np.all(spacing <= lim.spacing_m[1] + lim.height_step_m)
    heights = -pts[:, 2]
    assert np.all(heights >= lim.height_m[0] - 1e-9) and np.all(heights <= lim.height_m[1] + 1e-9)
    assert np.all(np.abs(np.diff(heights)) <= lim.height_step_m + 1e-9)
    d = np.diff(pts[:, :2], axis=0)
    headings = np.arctan2(d[:, 1], d[:, 0])
    turns = np.angle(np.exp(1j * np.diff(np.concatenate(([0.0], headings)))))
    assert np.all(np.abs(turns) <= lim.turn_rad + 1e-9)
    assert load_track(f"random:{seed}") == t


def test_random_is_seeded() -> None:
    assert random_track(7) == random_track(7)
    assert random_track(7) != random_track(8)


def test_geofence_contains_course() -> None:
    t = paper_track()
    assert all(t.geofence.contains(g.pos) for g in t.gates)
    assert not t.geofence.contains(np.array([0.0, 0.0, -50.0]))
    assert math.isfinite(t.lap_length_m())
