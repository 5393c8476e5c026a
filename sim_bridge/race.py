"""The lock-step race: the flight program's core (`app.flight_core.FlightCore`: mission, safety limits,
pipeline) flown on the simulator's clock, as fast as the CPU allows.

The same steps as the real flight, in the same order: arm, offboard (after PX4's > 1 s of stream),
climb, race with a 15 Hz perception tick and a 50 Hz setpoint stream, land. The core sees the vehicle
only through the telemetry the simulator reports (as PX4 would), and decides from its own gate count that
the course is done. The referee only scores. Two things end the *simulation* early, never the program's
decisions: a crash or miss the referee calls (the race is over; what the program would do next is not
simulated, to keep benchmarks fast), and `stop_at_landing` (benchmarks stop once the program has
commanded the landing, since PX4's descent adds nothing to the score).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.assemble import build_core
from app.config import FlyConfig
from app.flight_core import FlightCore
from app.flight_log import FlightLog, planner_share
from app.mission import Command, Phase
from app.pipeline import Selector, TickOutput
from firmware_interface.protocol import AutopilotError, NedSetpoint
from models.perception import Perception
from sim_bridge.crash_anatomy import crash_anatomy
from sim_bridge.lockstep import LockstepConfig, LockstepSim
from sim_bridge.lockstep_flight import approximate_gates
from sim_bridge.tracks import Track

RESULT_EVENTS = ("success", "gate_collision", "missed_gate", "ground", "geofence", "timeout", "failsafe")
POST_RESULT_S = 5.0  # after the referee's verdict, the program gets this long (sim time) to start landing


@dataclass(frozen=True)
class SimResult:
    """One simulated race, scored by the referee; `ended`/`exit_code` are the flight program's own view.
    `extra` carries the crash anatomy, the mean ground speed and the per-tick `Trace` (for the benchmark)."""

    success: bool
    lap_time_s: float | None
    gates_passed: int
    gates_total: int
    crash: str | None
    planner_share: dict[str, float]
    sim_time_s: float
    wall_time_s: float
    ended: str | None = None
    exit_code: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out = {"success": self.success, "lap_time_s": self.lap_time_s, "gates_passed": self.gates_passed,
               "gates_total": self.gates_total, "crash": self.crash, "planner_share": self.planner_share,
               "sim_time_s": round(self.sim_time_s, 4), "wall_time_s": round(self.wall_time_s, 4),
               "ended": self.ended, "exit_code": self.exit_code}
        out.update(self.extra)
        return out


def crash_of(outcome: str | None, ended: str | None) -> str | None:
    """The result's `crash`: the referee's verdict, or — when it has none, because the program stopped racing on
    its own — `timeout` (time limit, or no ending) or `failsafe` (any other fault)."""
    if outcome is not None:
        return None if outcome == "success" else outcome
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


def _execute(sim: LockstepSim, core: FlightCore, t_s: float, cmd: Command, sp: Any) -> None:
    if cmd is Command.STREAM and sp is not None:
        sim.set_position_velocity_acceleration_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.yaw_rad)
    elif cmd is Command.HOLD:
        sim.hold()
        core.log.write("command", t_s, command="hold", result="ok")
    elif cmd is Command.LAND:
        sim.land()
        core.log.write("command", t_s, command="land", result="ok")
    elif cmd is Command.DISARM:
        try:
            sim.disarm()
            core.log.write("command", t_s, command="disarm", result="ok")
        except AutopilotError as exc:
            core.log.write("command", t_s, command="disarm", result=f"failed: {exc}")
    elif cmd is Command.STOP:
        sim.stop_offboard()


def fly_lockstep(track: Track, cfg: FlyConfig, perception: Perception, selector: Selector, seed: int,
                 noise: str, log: FlightLog | None = None, stop_at_landing: bool = False,
                 on_step: Any = None) -> SimResult:
    """One race. `log` receives the flight log (kept in memory when None); `on_step(sim)` after each step."""
    t_wall = time.perf_counter()
    log = log or FlightLog(None)
    tick_dt = 1.0 / cfg.planner.tick_hz
    sp_dt = 1.0 / cfg.planner.setpoint_hz
    sim = LockstepSim(LockstepConfig(track, seed=seed, noise=noise, camera_hz=cfg.planner.tick_hz,
                                     time_limit_s=cfg.mission.time_limit_s + 30.0))
    core = build_core(cfg, track, perception, selector, log, priors=approximate_gates(track, seed))
    log.write("start", sim.t_s, track=track.name, seed=seed, noise=noise, planner=selector.name)
    tel = sim.telemetry()
    sim.arm()
    sim.start_offboard(NedSetpoint(tel.pos_ned_m, track.start.yaw_rad))
    core.start(sim.t_s, sim.telemetry())
    next_tick = next_sp = sim.t_s
    truth: list[np.ndarray] = []
    trace = Trace()
    verdict_t: float | None = None
    hard_end = sim.t_s + cfg.mission.time_limit_s + cfg.mission.land_timeout_s + 30.0
    eps = 0.5 * sim.vehicle.dt_s  # physics moves in whole ticks: an event is due within half a tick
    while not core.mission.done and sim.t_s < hard_end:
        t = sim.t_s
        if t >= next_tick - eps:
            frame = sim.latest_frame()
            racing = core.phase is Phase.RACE and sim.vehicle.outcome is None  # not the finish hover
            out = core.perception_tick(t, None if frame is None else frame.image_rgb,
                                       math.nan if frame is None else frame.t_s, -1 if frame is None else frame.seq,
                                       sim.telemetry())
            if out is not None:
                truth.append(sim.vehicle.state.pos_ned_m.copy())  # for the crash anatomy
                if racing:
                    trace.add(t, out, truth[-1])
            next_tick += tick_dt
            fresh_plan = True  # as in flight: the new plan is sent at once, not at the next 50 Hz slot
        else:
            fresh_plan = False
        if t >= next_sp - eps or fresh_plan:
            ctl = core.control(t, sim.telemetry())
            _execute(sim, core, t, ctl.command, ctl.setpoint)
            if t >= next_sp - eps:
                next_sp += sp_dt
        if stop_at_landing and core.phase in (Phase.LANDING, Phase.LANDED):
            break
        outcome = sim.vehicle.outcome
        if outcome is not None:
            if outcome != "success":
                break  # crashed or missed: the race is over
            verdict_t = t if verdict_t is None else verdict_t
            if t - verdict_t > POST_RESULT_S and core.phase not in (Phase.LANDING, Phase.LANDED):
                break
        sim.step(max(2.0 * eps, min(next_tick, next_sp) - sim.t_s))
        if on_step is not None:
            on_step(sim)
    core.end_record(sim.t_s)
    v = sim.vehicle
    outcome = v.outcome
    m = core.mission
    ended = None if m.reason is None else m.reason.value
    crash = crash_of(outcome, ended)
    return SimResult(
        success=outcome == "success", lap_time_s=v.lap_time_s, gates_passed=v.gates_passed,
        gates_total=v.gates_total, crash=crash, planner_share=planner_share(log.records) if log.records else {},
        sim_time_s=v.t_s, wall_time_s=time.perf_counter() - t_wall,
        ended=ended, exit_code=m.exit_code if m.done else None,
        extra={"phase": m.phase.value, "gates_counted": core.pipeline.target,
               "anatomy": None if crash is None or outcome is None else _anatomy(sim, track, log, truth, outcome),
               "mean_speed_m_s": trace.mean_speed_m_s(), "trace": trace.to_json(v.state.pos_ned_m)})

