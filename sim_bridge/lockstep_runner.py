"""`uds sim --transport lockstep --planner P`: one race on the lock-step simulator, flown by the pipeline core
with the learned perception (DroNet + CovNet on rendered frames) in the loop.

Climb, 15 Hz ticks with 60 Hz setpoints, landing and the approximate-gate prior: `sim_bridge.lockstep_flight`.

The lock-step camera renders at the 15 Hz tick rate, not 30 Hz: the tick only ever uses the newest frame,
so the in-between renders would cost half the wall time and change nothing but the noise draw.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from app.pipeline import FixedSelector, Pipeline, PipelineConfig, Selector, TickOutput
from app.planners import Strategy
from models.perception import Perception
from sim_bridge.lockstep import LockstepConfig, LockstepSim
from sim_bridge.lockstep_flight import TICK_HZ, approximate_gates, climb, fly_pipeline, land
from sim_bridge.tracks import Track


@dataclass(frozen=True)
class RunConfig:
    seed: int = 1_000_000
    noise: str = "paper"
    use_filter: bool = True
    time_limit_s: float = 90.0


def make_selector(planner: str, switcher_path: str | None = None) -> Selector:
    """A fixed strategy, `uds` (the switcher MLP) or `threshold` (its tuned σ²_sum rule); `oracle` flies
    min-vel between its branching decisions (see `sim_bridge.branching.fly_oracle`)."""
    if planner in ("uds", "threshold"):
        from models.switcher import SwitcherSelector, ThresholdSelector, default_switcher_path, load_switcher

        weights, ckpt = load_switcher(switcher_path or default_switcher_path())
        if planner == "uds":
            return SwitcherSelector(weights)
        th = ckpt["threshold"]
        return ThresholdSelector((float(th["thresholds"][0]), float(th["thresholds"][1])),
                                 tuple(Strategy(n) for n in th["strategies"]))  # type: ignore[arg-type]
    if planner == "oracle":
        return FixedSelector(Strategy.MIN_VEL)
    try:
        strategy = Strategy(planner)
    except ValueError:
        raise ValueError(f"planner {planner!r}: not a fixed strategy, uds, threshold or oracle") from None
    return FixedSelector(strategy)


def run_lockstep(track: Track, planner: str, perception: Perception, cfg: RunConfig = RunConfig(),
                 selector: Selector | None = None, verbose: bool = False,
                 switcher_path: str | None = None) -> dict[str, Any]:
    t_wall = time.perf_counter()
    sim = LockstepSim(LockstepConfig(track, seed=cfg.seed, noise=cfg.noise, camera_hz=TICK_HZ,
                                     time_limit_s=cfg.time_limit_s + 30.0))
    perception.reset()
    pipe = Pipeline(perception, selector or make_selector(planner, switcher_path), approximate_gates(track, cfg.seed),
                    PipelineConfig(use_filter=cfg.use_filter))
    climb(sim, track)
    seen = 0

    def show(out: TickOutput) -> None:
        nonlocal seen
        if verbose:
            for ev in sim.vehicle.events[seen:]:
                if ev.kind == "gate_passed" or ev.kind in ("success", "gate_collision", "missed_gate", "ground",
                                                           "geofence", "timeout", "failsafe"):
                    print(f"[sim {ev.t_s:6.2f} s] {ev.kind} {ev.detail}".rstrip(), flush=True)
            seen = len(sim.vehicle.events)

    if planner == "oracle":
        from sim_bridge.branching import fly_oracle  # branches the simulator: benchmarks only

        shares = fly_oracle(sim, pipe, cfg.time_limit_s)
    else:
        shares = fly_pipeline(sim, pipe, cfg.time_limit_s, show)
    land(sim)
    total = sum(shares.values()) or 1
    result = sim.result(time.perf_counter() - t_wall, {k: round(v / total, 4) for k, v in sorted(shares.items())})
    if result["crash"] is None and not result["success"]:
        result["crash"] = "timeout"
    result.update({"planner": planner, "seed": cfg.seed, "noise": cfg.noise, "track": track.name,
                   "filter": cfg.use_filter})
    return result
