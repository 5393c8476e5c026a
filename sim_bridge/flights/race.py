"""The lock-step race: the flight program itself (`app.flight.program.Flight`: preflight, arm, offboard, mission,
safety limits, 15 Hz perception tick, 50 Hz setpoint stream) flown on the simulator's clock, as fast as the
CPU allows (`sim_bridge.world.lockstep_loop`).

The program sees the vehicle only through the telemetry the simulator reports (as PX4 would), and decides
from its own gate count that the course is done. The referee only scores. Two things end the *simulation*
early, never the program's decisions: a crash or miss the referee calls (the race is over; what the program
would do next is not simulated, to keep benchmarks fast), and `stop_at_landing` (benchmarks stop once the
program has commanded the landing, since PX4's descent adds nothing to the score).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from app.core.mission import Phase
from app.core.pipeline import Selector, TickOutput
from app.flight.assemble import build_core
from app.flight.config import FlyConfig
from app.flight.flight_log import FlightLog, planner_share
from app.flight.recorder import FlightRecorder, recording_meta
from models.runtime.perception import Perception
from sim_bridge.flights.crash_anatomy import crash_anatomy
from sim_bridge.world.lockstep import LockstepConfig, LockstepSim
from sim_bridge.world.lockstep_loop import LockstepFlight
from sim_bridge.world.race_result import SimResult
from sim_bridge.world.referee import Outcome
from sim_bridge.world.tracks import Track, approximate_gates

RESULT_EVENTS = frozenset(o.value for o in Outcome)  # the referee's event kinds that end a flight
POST_RESULT_S = 5.0  # after the referee's verdict, the program gets this long (sim time) to start landing


def crash_of(outcome: Outcome | None, ended: str | None) -> str | None:
    """The result's `crash`: the referee's verdict, or — when it has none, because the program stopped racing on
    its own — `timeout` (time limit, or no ending) or `failsafe` (any other fault)."""
    if outcome is not None:
        return None if outcome is Outcome.SUCCESS else outcome.value
    return "timeout" if ended in (None, "time_limit") else "failsafe"


def _anatomy(sim: LockstepSim, track: Track, log: FlightLog, truth: list[np.ndarray],
             outcome: str) -> dict[str, Any]:
    events = sim.vehicle.events
    crash_t = next((e.t_s for e in reversed(events) if e.kind == outcome), sim.t_s)
    ticks = [r for r in log.records if r["kind"] == "tick"]
    return crash_anatomy(ticks, truth, [g.pos for g in track.gates],
                         [e.t_s for e in events if e.kind == "gate_passed"], crash_t).to_json()


class Trace:
    """A compact per-tick record of one race for the benchmark's plots: for each race tick until the referee's
    verdict, the time, σ²_sum (CovNet's four variances summed; None while it warms up or on a fault), the
    strategy flown and the true horizontal position; plus the true position where the flight ended."""

    def __init__(self) -> None:
        self.t_s: list[float] = []
        self.sigma2_sum: list[float | None] = []
        self.strategy: list[str] = []
        self.north_m: list[float] = []
        self.east_m: list[float] = []

    def add(self, t_s: float, out: TickOutput, pos_ned_m: np.ndarray) -> None:
        est = out.estimate
        warm = est is not None and est.var is not None and est.fault is None
        self.t_s.append(round(float(t_s), 3))
        self.sigma2_sum.append(round(float(out.features[16]), 5) if warm else None)
        self.strategy.append(out.strategy.value)
        self.north_m.append(round(float(pos_ned_m[0]), 3))
        self.east_m.append(round(float(pos_ned_m[1]), 3))

    def mean_speed_m_s(self) -> float | None:
        """Horizontal path length of the true trajectory (sampled at the ticks) over the race's duration."""
        if len(self.t_s) < 2 or self.t_s[-1] <= self.t_s[0]:
            return None
        ne = np.column_stack([self.north_m, self.east_m])
        path = float(np.linalg.norm(np.diff(ne, axis=0), axis=1).sum())
        return round(path / (self.t_s[-1] - self.t_s[0]), 3)

    def to_json(self, end_pos_ned_m: np.ndarray) -> dict[str, Any]:
        return {"t_s": self.t_s, "sigma2_sum": self.sigma2_sum, "strategy": self.strategy,
                "north_m": self.north_m, "east_m": self.east_m,
                "end_ne_m": [round(float(end_pos_ned_m[0]), 3), round(float(end_pos_ned_m[1]), 3)]}


def fly_lockstep(track: Track, cfg: FlyConfig, perception: Perception, selector: Selector, seed: int,
                 noise: str, log: FlightLog | None = None, stop_at_landing: bool = False,
                 on_step: Callable[[LockstepSim], None] | None = None, window_ticks: int = 0,
                 on_window: Callable[[LockstepFlight], None] | None = None,
                 on_tick: Callable[[float, TickOutput], None] | None = None,
                 record_dir: Path | None = None, switcher_path: str | None = None,
                 style: str = "classic") -> SimResult:
    """One race: `Flight` on the simulator's clock (`sim_bridge.world.lockstep_loop`). `log` receives the flight
    log (kept in memory when None); `on_step(sim)` whenever the loop is idle; `on_tick(t, out)` after each
    perception tick; `record_dir`: write a recording there (`uds replay`); `style`: the renderer's style
    family. With `on_window`, the flight
    pauses every `window_ticks` perception ticks (and once before the first) and `on_window(flight)` may
    branch it or change its selector: the oracle and the label generation fly this way."""
    t_wall = time.perf_counter()
    log = log or FlightLog(None)
    sim = LockstepSim(LockstepConfig(track, seed=seed, noise=noise, camera_hz=cfg.planner.tick_hz,
                                     time_limit_s=cfg.mission.time_limit_s + 30.0, style=style))
    core = build_core(cfg, track, perception, selector, log, priors=approximate_gates(track, seed))
    truth: list[np.ndarray] = []
    trace = Trace()

    def tick(t_s: float, out: TickOutput) -> None:
        truth.append(sim.vehicle.state.pos_ned_m.copy())  # for the crash anatomy
        if core.phase is Phase.RACE and sim.vehicle.outcome is None:  # not the finish hover
            trace.add(t_s, out, truth[-1])
        if on_tick is not None:
            on_tick(t_s, out)

    recorder = None
    if record_dir is not None:
        recorder = FlightRecorder(record_dir, recording_meta(cfg, core.pipeline.priors,
                                                             getattr(perception, "meta", None),
                                                             cfg.planner.name, switcher_path))
    flight = LockstepFlight(sim, cfg, core, on_tick=tick, recorder=recorder)
    hard_end = sim.t_s + cfg.mission.time_limit_s + cfg.mission.land_timeout_s + 30.0
    verdict_t: float | None = None  # when the referee called the course a success
    over = False
    next_window = window_ticks if on_window is not None else -1

    def race_over() -> bool:
        nonlocal verdict_t, over
        if on_step is not None:
            on_step(sim)
        outcome, landing = sim.vehicle.outcome, core.phase in (Phase.LANDING, Phase.LANDED)
        if outcome == "success" and verdict_t is None:
            verdict_t = sim.t_s
        over = over or (stop_at_landing and landing) or sim.t_s >= hard_end or \
            (outcome is not None and outcome != "success") or \
            (verdict_t is not None and sim.t_s - verdict_t > POST_RESULT_S and not landing)
        return over

    def pause() -> bool:
        return race_over() or 0 < next_window <= core.ticks

    try:
        if on_window is not None:
            on_window(flight)
        flight.start()
        while not flight.done and not over:
            flight.run_until(pause)
            if on_window is not None and not flight.done and not over:
                on_window(flight)
                next_window += window_ticks
        ended_itself = flight.result() is not None
    finally:
        flight.close()
        if recorder is not None:
            recorder.close(log.path)
    if not ended_itself:  # the simulation stopped it: record where it was
        core.end_record(sim.t_s)
    v = sim.vehicle
    outcome = v.outcome
    m = core.mission
    ended = None if m.reason is None else m.reason.value
    crash = crash_of(outcome, ended)
    return SimResult(
        success=outcome is Outcome.SUCCESS, lap_time_s=v.lap_time_s, gates_passed=v.gates_passed,
        gates_total=v.gates_total, crash=crash, planner_share=planner_share(log.records) if log.records else {},
        sim_time_s=v.t_s, wall_time_s=time.perf_counter() - t_wall,
        ended=ended, exit_code=m.exit_code if m.done else None,
        extra={"phase": m.phase.value, "gates_counted": core.pipeline.target,
               "anatomy": None if crash is None or outcome is None else _anatomy(sim, track, log, truth, outcome),
               "mean_speed_m_s": trace.mean_speed_m_s()},
        trace=trace.to_json(v.state.pos_ned_m))

