"""`uds sim --transport lockstep --planner P`: one race on the lock-step simulator with the learned perception
(DroNet + CovNet on rendered frames) in the loop.

Every planner flies the flight program itself (`app.flight.program.Flight`: mission, safety limits, 15 Hz ticks,
50 Hz setpoints) on the simulator's clock (`sim_bridge.flights.race.fly_lockstep`). The oracle also pauses the
flight at each decision, branches it and flies the cheapest strategy to the next one
(`sim_bridge.flights.branching`).

The lock-step camera renders at the 15 Hz tick rate, not 30 Hz: the tick only ever uses the newest frame,
so the in-between renders would cost half the wall time and change nothing but the noise draw.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from app.core.pipeline import MAX_VAR_SUM, UNFAMILIAR_NU, FixedSelector, Selector
from app.core.planners import SELECTORS, Strategy
from app.flight.assemble import make_selector as assemble_selector
from app.flight.config import FlyConfig, parse_config
from app.flight.flight_log import FlightLog
from models.runtime.perception import Perception
from sim_bridge.flights.race import RESULT_EVENTS, fly_lockstep
from sim_bridge.world.lockstep import LockstepSim
from sim_bridge.world.race_result import SimResult
from sim_bridge.world.tracks import Track


@dataclass(frozen=True)
class RunConfig:
    seed: int = 1_000_000
    noise: str = "paper"
    use_filter: bool = True
    time_limit_s: float = 90.0
    style: str = "classic"  # the renderer's style family
    unfamiliar_nu: float = UNFAMILIAR_NU  # the flight's hold on unfamiliar frames ([planner] unfamiliar_nu; 1e9: off)
    max_var_sum: float = MAX_VAR_SUM  # measurements with a larger σ²_sum are not used ([planner] max_var_sum; 1e9: off)


def make_selector(planner: str, switcher_path: str | None = None) -> Selector:
    """As `app.flight.assemble.make_selector`, plus `oracle`, which flies min-vel between its branching decisions
    (see `sim_bridge.flights.branching.fly_oracle`)."""
    if planner == "oracle":
        return FixedSelector(Strategy.MIN_VEL)
    return assemble_selector(planner, switcher_path)


def flight_config(planner: str, cfg: RunConfig) -> FlyConfig:
    """The flight program's configuration for a simulated race (everything else at its defaults)."""
    return parse_config({"planner": {"name": planner if planner in SELECTORS else "min-vel",
                                     "use_filter": cfg.use_filter, "unfamiliar_nu": cfg.unfamiliar_nu,
                                     "max_var_sum": cfg.max_var_sum},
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
                 stop_at_landing: bool = False, record_dir: Path | None = None) -> SimResult:
    sel = selector or make_selector(planner, switcher_path)
    on_window = None
    if planner == "oracle":
        from sim_bridge.flights.branching import DECISION_TICKS, oracle  # branches the simulator: benchmarks only

        on_window = oracle()
    log = FlightLog(log_path, keep=True) if log_path else None
    try:
        result = fly_lockstep(track, flight_config(planner, cfg), perception, sel, cfg.seed, cfg.noise,
                              log=log, stop_at_landing=stop_at_landing, on_step=_Printer() if verbose else None,
                              window_ticks=DECISION_TICKS if on_window is not None else 0,
                              on_window=on_window, record_dir=record_dir, switcher_path=switcher_path,
                              style=cfg.style)
    finally:
        if log is not None:
            log.close()
    return replace(result, planner=planner, seed=cfg.seed, noise=cfg.noise, track=track.name,
                   use_filter=cfg.use_filter)
