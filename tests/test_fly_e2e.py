"""The flight program end to end: `uds fly` against `uds sitl` in two processes, as a user runs them, and the
lock-step race against the real-time MAVLink race for the same seed and course."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from app.flight.assemble import make_selector
from app.flight.config import parse_config
from models.runtime.perception import load_perception
from sim_bridge.flights.mavlink_race import fly_mavlink
from sim_bridge.flights.race import fly_lockstep
from sim_bridge.world.tracks import load_track

pytestmark = pytest.mark.e2e

TWO_GATES = {"name": "two-gates",
             "gates": [{"position_ned_m": [6.0, 0.0, -2.0], "yaw_rad": 0.0},
                       {"position_ned_m": [11.0, 3.0, -2.5], "yaw_rad": 0.96}],
             "start": {"position_ned_m": [0.0, 0.0, 0.0], "yaw_rad": 0.0}}


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_lockstep_and_mavlink_fly_the_same_program() -> None:
    track = load_track("paper")
    cfg = parse_config({"planner": {"name": "uds"}, "mission": {"time_limit_s": 60.0}})
    perception = load_perception("onnx")
    lock = fly_lockstep(track, cfg, perception, make_selector("uds"), 1_000_000, "none")
    mav = fly_mavlink(track, cfg, perception, make_selector("uds"), 1_000_000, "none")
    assert lock.success and mav.success
    assert lock.gates_passed == mav.gates_passed == len(track.gates)
    assert lock.ended == mav.ended == "course_done" and lock.exit_code == mav.exit_code == 0
    assert lock.lap_time_s is not None and mav.lap_time_s is not None
    assert abs(mav.lap_time_s - lock.lap_time_s) <= 0.15 * lock.lap_time_s
    # The same program: the same strategies fly, in similar shares (real-time jitter moves single ticks,
    # and the shipped switcher splits its time nearly evenly between two of them).
    names = set(lock.planner_share) | set(mav.planner_share)
    tv = 0.5 * sum(abs(lock.planner_share.get(n, 0.0) - mav.planner_share.get(n, 0.0)) for n in names)
    assert tv <= 0.25, (lock.planner_share, mav.planner_share)
    # Each strategy that flies a fifth of either flight flies over 5 % of the other. (Not "the same strategies over
    # 10 % in both": lock-step flies min-acc 14 % of this one, and on a loaded machine the real-time race's
    # jitter took it under 10 %.)
    for a, b in ((lock.planner_share, mav.planner_share), (mav.planner_share, lock.planner_share)):
        assert all(b.get(n, 0.0) > 0.05 for n, v in a.items() if v > 0.2), (lock.planner_share, mav.planner_share)


def test_bench_runtime_reports_every_figure(tmp_path: Path) -> None:
    from sim_bridge.bench.runtime import run_bench_runtime

    track = tmp_path / "two.json"
    track.write_text(json.dumps(TWO_GATES))
    r = run_bench_runtime(track=str(track), noise="none", planner="min-jerk").to_json()
    assert r["flight"]["exit_code"] == 0
    for key in ("frame_to_setpoint_ms", "setpoint_period_ms", "perception_ms", "pipeline_ms"):
        assert r[key]["n"] > 5 and 0 < r[key]["median"] <= r[key]["p99"] <= r[key]["max"], key
    # start → ready counts from the process's start: inside a test session that is the session's start
    assert 0 < r["cpu_pct"] < 200 and r["rss_peak_mb"] > 50 and r["start_to_ready_s"] > 0
