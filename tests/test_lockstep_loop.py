"""The flight program on the simulator's clock: the lock-step race, its pauses and its branches are `Flight`.

Each flight here is the whole program (preflight, arm, offboard, mission, 50 Hz stream, 15 Hz tick) with the
shipped networks on rendered frames, run on a `LockstepLoop`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.core.pipeline import FixedSelector, TickOutput, TickReason
from app.core.planners import SWITCHER_CLASSES, Strategy
from app.flight.assemble import build_core
from app.flight.flight_log import FlightLog
from models.runtime.perception import Perception, load_perception
from sim_bridge.flights.branching import rollout_costs
from sim_bridge.flights.lockstep_runner import RunConfig, flight_config
from sim_bridge.flights.race import fly_lockstep
from sim_bridge.world.lockstep import LockstepConfig, LockstepSim
from sim_bridge.world.lockstep_loop import LockstepFlight
from sim_bridge.world.tracks import approximate_gates, load_track

SEED = 1_000_002


@pytest.fixture(scope="module")
def perception() -> Perception:
    return load_perception("onnx", threads=1)


def _tick_key(t_s: float, out: TickOutput) -> tuple[Any, ...]:
    sp = out.setpoint(t_s)
    return (round(t_s, 9), out.strategy, out.reason, tuple(sp.pos_ned_m), tuple(sp.vel_ned_m_s), tuple(out.features))


def _started_flight(perception: Perception, strategy: Strategy,
                   on_tick: Any = None) -> tuple[LockstepFlight, LockstepSim]:
    track = load_track(f"random:{SEED}")
    cfg = flight_config(strategy.value, RunConfig(seed=SEED))
    sim = LockstepSim(LockstepConfig(track, seed=SEED, noise="paper", camera_hz=cfg.planner.tick_hz))
    core = build_core(cfg, track, perception, FixedSelector(strategy), FlightLog(None),
                      priors=approximate_gates(track, SEED))
    return LockstepFlight(sim, cfg, core, on_tick=on_tick).start(), sim


@pytest.mark.slow
def test_the_lockstep_race_is_the_flight_program(perception: Perception) -> None:
    log = FlightLog(None)
    result = fly_lockstep(load_track("paper"), flight_config("min-vel", RunConfig(noise="none")), perception,
                          FixedSelector(Strategy.MIN_VEL), 1_000_000, "none", log=log)
    assert result.success and result.ended == "course_done" and result.exit_code == 0
    kinds = {r["kind"] for r in log.records}
    assert {"start", "preflight", "command", "mission", "tick", "state", "end"} <= kinds
    commands = [r["command"] for r in log.records if r["kind"] == "command"]
    assert commands[:4] == ["connect", "health", "arm", "offboard"] and "land" in commands
    phases = [r["to"] for r in log.records if r["kind"] == "mission"]
    assert phases[:3] == ["climb", "race", "finish"] and phases[-1] == "landed"


@pytest.mark.slow
def test_a_branch_resumes_the_flight_exactly(perception: Perception) -> None:
    """From the same state, a branch and the flight it was copied from make the same decisions, tick for tick."""
    main_ticks: list[tuple[Any, ...]] = []
    flight, sim = _started_flight(perception, Strategy.MIN_JERK, lambda t, o: main_ticks.append(_tick_key(t, o)))
    flight.run_until(lambda: flight.core.ticks >= 15)
    assert flight.core.phase.value == "race" and not flight.done
    buffer = flight.core.pipeline.perception.snapshot()
    branch_ticks: list[tuple[Any, ...]] = []
    twin = flight.branch(FixedSelector(Strategy.MIN_JERK), on_tick=lambda t, o: branch_ticks.append(_tick_key(t, o)))
    assert twin.sim is not sim and twin.core is not flight.core
    twin.run_until(lambda: twin.core.ticks >= 30)
    flight.core.pipeline.perception.restore(buffer)
    before = len(main_ticks)
    flight.run_until(lambda: flight.core.ticks >= 30)
    twin.close()
    flight.close()
    assert len(branch_ticks) == 15 and main_ticks[before:] == branch_ticks
    assert np.array_equal(twin.sim.vehicle.state.pos_ned_m, sim.vehicle.state.pos_ned_m)


@pytest.mark.slow
def test_labelling_a_flight_does_not_change_it(perception: Perception) -> None:
    """The label generation flies the race: pausing it every 10 ticks and rolling a strategy out from each
    pause leaves the race as it was, and each rollout's first tick is the race's next tick."""
    track = load_track(f"random:{SEED}")
    cfg = flight_config("min-jerk", RunConfig(seed=SEED, time_limit_s=7.0))  # the first gates are enough

    def fly(on_window: Any) -> Any:
        ticks: list[tuple[Any, ...]] = []
        result = fly_lockstep(track, cfg, perception, FixedSelector(Strategy.MIN_JERK), SEED, "paper",
                              stop_at_landing=True, window_ticks=10 if on_window else 0, on_window=on_window,
                              on_tick=lambda t, o: ticks.append(_tick_key(t, o)))
        return result, ticks

    firsts: list[tuple[int, tuple[Any, ...]]] = []

    def window(flight: LockstepFlight) -> None:
        if flight.core.last_output is None:
            return
        buffer = flight.core.pipeline.perception.snapshot()
        got: list[tuple[Any, ...]] = []
        twin = flight.branch(FixedSelector(Strategy.MIN_JERK), on_tick=lambda t, o: got.append(_tick_key(t, o)))
        n = flight.core.ticks
        twin.run_until(lambda: twin.core.ticks > n)
        twin.close()
        flight.core.pipeline.perception.restore(buffer)
        firsts.append((n, got[0]))
        if flight.sim.vehicle.gates_passed < len(track.gates):
            rollout_costs(flight, 2.0, classes=(Strategy.MIN_JERK,))

    plain, plain_ticks = fly(None)
    labelled, labelled_ticks = fly(window)
    assert len(firsts) >= 3
    assert (plain.success, plain.lap_time_s, plain.crash) == (labelled.success, labelled.lap_time_s, labelled.crash)
    assert plain_ticks == labelled_ticks
    for n, first in firsts:
        assert labelled_ticks[n] == first  # the race's tick n + 1 (0-based n): the rollout's first


@pytest.mark.slow
def test_a_rollout_through_the_gate_after_next_flies_on(perception: Perception) -> None:
    """`gates_ahead` 2 flies each rollout on through the gate after the target: it ends later, past a second
    pass, and the one-gate figures from the same pause are as before."""
    flight, sim = _started_flight(perception, Strategy.MIN_JERK)
    flight.run_until(lambda: flight.core.last_output is not None and flight.core.last_output.reason is TickReason.TRACK)
    assert sim.vehicle.gates_passed == 0
    only = (Strategy.MIN_JERK,)
    one = rollout_costs(flight, 12.0, classes=only)
    two = rollout_costs(flight, 12.0, classes=only, gates_ahead=2)
    again = rollout_costs(flight, 12.0, classes=only)
    with pytest.raises(ValueError, match="gates_ahead"):
        rollout_costs(flight, 12.0, classes=only, gates_ahead=0)
    flight.close()
    k = SWITCHER_CLASSES.index(Strategy.MIN_JERK)
    assert one.outcomes[k].value == two.outcomes[k].value == "arrived"
    assert two.arrival_s[k] > one.arrival_s[k] + 0.5  # the second gate is metres further on
    assert np.array_equal(one.costs, again.costs, equal_nan=True)
    assert sim.vehicle.gates_passed == 0  # the flight itself never moved
