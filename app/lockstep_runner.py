"""`uds sim --transport lockstep --planner P`: one race on the lock-step simulator, flown by the pipeline core
with the learned perception (DroNet + CovNet on rendered frames) in the loop.

Flight: arm and climb in offboard to the first gate's height above the start (takeoff is not timed; the lap
is first gate → last gate, DESIGN / issue 2), then a 15 Hz perception tick drives `app.pipeline.Pipeline`
and its trajectory is sampled at 60 Hz as position + velocity + acceleration + yaw setpoints. After the last
gate (or any end of the flight) the drone lands. The pipeline knows the course only as the organisers'
approximate gate positions (`approximate_gates`: the truth perturbed per seed), used as a prior.

The lock-step camera renders at the 15 Hz tick rate, not 30 Hz: the tick only ever uses the newest frame,
so the in-between renders would cost half the wall time and change nothing but the noise draw.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.pipeline import FixedSelector, Pipeline, PipelineConfig, Selector, TickOutput, VehicleState
from app.planners import Strategy
from firmware_interface.protocol import NedSetpoint
from models.perception import Perception
from sim_bridge.lockstep import LockstepConfig, LockstepSim
from sim_bridge.tracks import Track

TICK_HZ = 15.0
SETPOINT_PER_TICK = 4  # 60 Hz setpoints
CLIMB_TIMEOUT_S = 8.0
PRIOR_SIGMA_NE_M = 0.5
PRIOR_SIGMA_D_M = 0.2
PRIOR_SIGMA_YAW_RAD = math.radians(5.0)


@dataclass(frozen=True)
class RunConfig:
    seed: int = 1_000_000
    noise: str = "paper"
    use_filter: bool = True
    time_limit_s: float = 90.0


def _state(sim: LockstepSim) -> VehicleState:
    st = sim.vehicle.state
    return VehicleState(st.pos_ned_m.copy(), st.vel_ned_m_s.copy(), st.quat_wxyz.copy(), st.omega_body_rad_s.copy())


def climb(sim: LockstepSim, track: Track) -> None:
    """Offboard climb to the first gate's height over the start point, facing the course."""
    start = track.start.pos
    first = track.gates[0].pos
    target = np.array([start[0], start[1], first[2]])
    yaw = math.atan2(first[1] - start[1], first[0] - start[0])
    sim.start_offboard(NedSetpoint(target, yaw, np.zeros(3), np.zeros(3)))
    sim.arm()
    t_end = sim.t_s + CLIMB_TIMEOUT_S
    while sim.t_s < t_end and sim.vehicle.outcome is None:
        sim.set_position_velocity_acceleration_ned(target, np.zeros(3), np.zeros(3), yaw)
        sim.step(0.1)
        st = sim.vehicle.state
        if abs(st.pos_ned_m[2] - target[2]) < 0.15 and float(np.linalg.norm(st.vel_ned_m_s)) < 0.3:
            break


def fly_pipeline(sim: LockstepSim, pipe: Pipeline, time_limit_s: float,
                 on_tick: Callable[[TickOutput], None] | None = None) -> Counter[str]:
    """Tick the pipeline until the referee ends the flight or the pipeline passed every gate."""
    shares: Counter[str] = Counter()
    dt_tick = 1.0 / TICK_HZ
    t_end = sim.t_s + time_limit_s
    sim.step(dt_tick)
    while sim.vehicle.outcome is None and not pipe.done and sim.t_s < t_end:
        out = step_tick(sim, pipe)
        shares[out.strategy.value] += 1
        if on_tick is not None:
            on_tick(out)
    return shares


def step_tick(sim: LockstepSim, pipe: Pipeline, stop_gate: int | None = None) -> TickOutput:
    """One 15 Hz tick: the pipeline on the newest frame, then its trajectory streamed at 60 Hz for one tick
    (stopping early when the flight ends or the referee counts gate `stop_gate` passed)."""
    dt_tick = 1.0 / TICK_HZ
    frame = sim.latest_frame()
    out = pipe.tick(sim.t_s, None if frame is None else frame.image_rgb, _state(sim))
    for _ in range(SETPOINT_PER_TICK):
        sp = out.setpoint(sim.t_s)
        sim.set_position_velocity_acceleration_ned(sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2,
                                                   out.trajectory.yaw_rad)
        sim.step(dt_tick / SETPOINT_PER_TICK)
        if sim.vehicle.outcome is not None or (stop_gate is not None and sim.vehicle.gates_passed > stop_gate):
            break
    return out


def land(sim: LockstepSim) -> None:
    if sim.vehicle.armed and sim.vehicle.outcome in (None, "success"):
        sim.land()
        for _ in range(300):
            if not sim.vehicle.armed:
                break
            sim.step(0.1)


def approximate_gates(track: Track, seed: int) -> list[tuple[np.ndarray, float]]:
    """The organisers' approximate gate positions: truth + N(0, 0.5 m) north/east, N(0, 0.2 m) down, N(0, 5°) yaw.

    The pipeline uses them only as the filter's prior and to turn toward an unseen gate.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    out = []
    for g in track.gates:
        off = rng.normal(0.0, [PRIOR_SIGMA_NE_M, PRIOR_SIGMA_NE_M, PRIOR_SIGMA_D_M])
        out.append((g.pos + off, float(g.yaw_rad + rng.normal(0.0, PRIOR_SIGMA_YAW_RAD))))
    return out


def make_selector(planner: str, switcher_path: str | None = None) -> Selector:
    """A fixed strategy, `uds` (the switcher MLP) or `threshold` (its tuned σ²_sum rule); `oracle` flies
    min-vel between its branching decisions (see `models.planner_data.fly_oracle`)."""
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
        from models.planner_data import fly_oracle  # branches the simulator: benchmarks only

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
