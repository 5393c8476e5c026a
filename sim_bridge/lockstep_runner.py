"""`uds sim --transport lockstep --planner P`: one race on the lock-step simulator with the learned perception
(DroNet + CovNet on rendered frames) in the loop.

Every planner but `oracle` flies the flight program's own core (`sim_bridge.race.fly_lockstep`: mission,
safety limits, 15 Hz ticks, 50 Hz setpoints) on the simulator's clock. The oracle branches the simulator
at each decision, so it flies the label rollouts' loop (`sim_bridge.lockstep_flight`: climb, 15 Hz ticks
with 60 Hz setpoints, landing).

The lock-step camera renders at the 15 Hz tick rate, not 30 Hz: the tick only ever uses the newest frame,
so the in-between renders would cost half the wall time and change nothing but the noise draw.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from app.assemble import make_selector as assemble_selector
from app.config import SELECTORS, FlyConfig, parse_config
from app.flight_log import FlightLog
from app.pipeline import FixedSelector, Pipeline, PipelineConfig, Selector, TickOutput
from app.planners import Strategy
from models.perception import Perception
from sim_bridge.lockstep import LockstepConfig, LockstepSim
from sim_bridge.lockstep_flight import TICK_HZ, approximate_gates, climb, land
from sim_bridge.race import RESULT_EVENTS, Trace, fly_lockstep
from sim_bridge.tracks import Track


@dataclass(frozen=True)
class RunConfig:
    seed: int = 1_000_000
    noise: str = "paper"
    use_filter: bool = True
    time_limit_s: float = 90.0


def make_selector(planner: str, switcher_path: str | None = None) -> Selector:
    """As `app.assemble.make_selector`, plus `oracle`, which flies min-vel between its branching decisions
    (see `sim_bridge.branching.fly_oracle`)."""
    if planner == "oracle":
        return FixedSelector(Strategy.MIN_VEL)
    return assemble_selector(planner, switcher_path)


def flight_config(planner: str, cfg: RunConfig) -> FlyConfig:
    """The flight program's configuration for a simulated race (everything else at its defaults)."""
    return parse_config({"planner": {"name": planner if planner in SELECTORS else "min-vel",
                                     "use_filter": cfg.use_filter},
                         "mission": {"time_limit_s": cfg.time_limit_s}})


class _Printer:
    """Prints the referee's gate passes and verdict as they happen."""

    def __init__(self) -> None:
        self.seen = 0

    def __call__(self, sim: LockstepSim) -> None:
        for ev in sim.vehicle.events[self.seen:]:
            if ev.kind == "gate_passed" or ev.kind in RESULT_EVENTS:
                print(f"[sim {ev.t_s:6.2f} s] {ev.kind} {ev.detail}".rstrip(), flush=True)
        self.seen = len(sim.vehicle.events)


def run_lockstep(track: Track, planner: str, perception: Perception, cfg: RunConfig = RunConfig(),
                 selector: Selector | None = None, verbose: bool = False,
                 switcher_path: str | None = None, log_path: str | None = None,
                 stop_at_landing: bool = False) -> dict[str, Any]:
    sel = selector or make_selector(planner, switcher_path)
    if planner == "oracle":
        result = _run_oracle(track, sel, perception, cfg, verbose)
    else:
        log = FlightLog(log_path, keep=True) if log_path else None
        try:
            result = fly_lockstep(track, flight_config(planner, cfg), perception, sel, cfg.seed, cfg.noise,
                                  log=log, stop_at_landing=stop_at_landing,
                                  on_step=_Printer() if verbose else None).to_json()
        finally:
            if log is not None:
                log.close()
    result.update({"planner": planner, "seed": cfg.seed, "noise": cfg.noise, "track": track.name,
                   "filter": cfg.use_filter})
    return result


def _run_oracle(track: Track, sel: Selector, perception: Perception, cfg: RunConfig,
                verbose: bool) -> dict[str, Any]:
    from sim_bridge.branching import fly_oracle  # branches the simulator: benchmarks only

    t_wall = time.perf_counter()
    sim = LockstepSim(LockstepConfig(track, seed=cfg.seed, noise=cfg.noise, camera_hz=TICK_HZ,
                                     time_limit_s=cfg.time_limit_s + 30.0))
    perception.reset()
    pipe = Pipeline(perception, sel, approximate_gates(track, cfg.seed), PipelineConfig(use_filter=cfg.use_filter))
    climb(sim, track)
    trace = Trace()

    def on_tick(out: TickOutput) -> None:
        # The truth just after the tick's streaming (which stops at the referee's verdict, ending the race).
        trace.add(sim.t_s, out, sim.vehicle.state.pos_ned_m)

    shares = fly_oracle(sim, pipe, cfg.time_limit_s, on_tick=on_tick)
    end_pos = sim.vehicle.state.pos_ned_m.copy()  # before the landing: where a crash happened
    if verbose:
        _Printer()(sim)
    land(sim)
    total = sum(shares.values()) or 1
    result = sim.result(time.perf_counter() - t_wall, {k: round(v / total, 4) for k, v in sorted(shares.items())})
    result.update({"mean_speed_m_s": trace.mean_speed_m_s(), "trace": trace.to_json(end_pos)})
    if result["crash"] is None and not result["success"]:
        result["crash"] = "timeout"
    return result
