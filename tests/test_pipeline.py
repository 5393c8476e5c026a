"""The per-tick pipeline and the lock-step runner, with the shipped DroNet + CovNet on rendered frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.core.pipeline import FixedSelector, TickOutput
from app.core.planners import Strategy
from app.flight.assemble import build_core
from app.flight.flight_log import FlightLog
from models.runtime.perception import load_perception
from sim_bridge.flights.lockstep_runner import RunConfig, flight_config, run_lockstep
from sim_bridge.world.lockstep import LockstepConfig, LockstepSim
from sim_bridge.world.lockstep_loop import LockstepFlight
from sim_bridge.world.tracks import approximate_gates, load_track

WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "weights"
SIM_KEYS = {"success", "lap_time_s", "gates_passed", "gates_total", "crash", "planner_share", "sim_time_s",
            "wall_time_s"}


@pytest.fixture(scope="module")
def perception():  # type: ignore[no-untyped-def]
    return load_perception("onnx", threads=1)


@pytest.mark.slow
def test_min_vel_flies_the_paper_course_clean(perception) -> None:  # type: ignore[no-untyped-def]
    r = run_lockstep(load_track("paper"), "min-vel", perception, RunConfig(noise="none", seed=1_000_000)).to_json()
    assert SIM_KEYS <= set(r)
    assert r["success"] and r["gates_passed"] == r["gates_total"] == 7 and r["crash"] is None
    assert abs(sum(r["planner_share"].values()) - 1.0) < 1e-3 and r["planner_share"]["min-vel"] > 0.9


@pytest.mark.slow
def test_setpoints_stay_continuous_across_ticks(perception) -> None:  # type: ignore[no-untyped-def]
    """Each new plan starts where the last one commanded: p and v never jump between ticks."""
    seed = 1_000_003
    track = load_track(f"random:{seed}")
    cfg = flight_config("min-jerk", RunConfig(seed=seed))
    sim = LockstepSim(LockstepConfig(track, seed=seed, noise="paper", camera_hz=15.0))
    core = build_core(cfg, track, perception, FixedSelector(Strategy.MIN_JERK), FlightLog(None),
                      priors=approximate_gates(track, seed))
    prev: list[TickOutput] = []
    jumps = []

    def on_tick(t_s: float, out: TickOutput) -> None:
        if prev:
            a, b = prev[-1].setpoint(t_s), out.setpoint(t_s)
            jumps.append(max(np.abs(a.pos_ned_m - b.pos_ned_m).max(), np.abs(a.vel_ned_m_s - b.vel_ned_m_s).max()))
        prev.append(out)

    flight = LockstepFlight(sim, cfg, core, on_tick=on_tick).start()
    flight.run_until(lambda: core.ticks >= 120 or sim.vehicle.outcome is not None)
    flight.close()
    assert len(jumps) > 30 and max(jumps) < 1e-6


@pytest.mark.slow
def test_sim_cli_flies_a_random_course_and_writes_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "--planner", "min-jerk-stop", "--track", "random:1000004", "--noise", "paper", "--quiet",
               "--json", "--out", str(tmp_path)])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == (0 if res["success"] else 1)
    assert SIM_KEYS <= set(res) and res["gates_total"] >= 6
    assert json.loads((tmp_path / "result.json").read_text())["gates_passed"] == res["gates_passed"]


def test_missing_switcher_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--planner", "uds", "--switcher", str(tmp_path / "none.pt"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such weights file" in err[0]


@pytest.mark.slow
@pytest.mark.parametrize("planner", ["uds", "threshold"])
def test_learned_and_threshold_selectors_fly(planner: str, perception) -> None:  # type: ignore[no-untyped-def]
    r = run_lockstep(load_track("paper"), planner, perception, RunConfig(noise="none", seed=1_000_000)).to_json()
    assert SIM_KEYS <= set(r) and r["gates_passed"] >= 1
    classes = {"min-vel", "min-acc", "min-jerk", "min-jerk-stop", "safe"}
    assert set(r["planner_share"]) <= classes and abs(sum(r["planner_share"].values()) - 1.0) < 1e-3


def test_tick_reasons_and_rollout_outcomes_keep_their_strings() -> None:
    """Enums inside, the same strings at the JSON edge; label files store the rollout outcome as its code."""
    from app.core.pipeline import TickReason
    from sim_bridge.flights.branching import RolloutOutcome

    assert [r.value for r in TickReason] == ["track", "coast", "commit", "search", "fault",
                                                 "unfamiliar", "done"]
    assert json.dumps({"reason": TickReason.COMMIT}) == '{"reason": "commit"}'
    assert TickReason("search") is TickReason.SEARCH
    assert [(o.value, o.code) for o in RolloutOutcome] == [("crash", 0), ("arrived", 1), ("horizon", 2), ("skipped", 3)]
