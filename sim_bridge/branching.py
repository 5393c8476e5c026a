"""Simulator branching: snapshot the lock-step flight and roll every switcher class forward from the same state.

Used by the hindsight oracle (`uds sim --planner oracle`, benchmarks only) and by the switcher's label
generation (`models.training.planner_data`).

A snapshot holds the whole state (vehicle, camera schedule position, pipeline, CovNet's ring buffer). From
it each of the 5 strategies is rolled forward with the same noise and the same perception until the referee
counts the target gate passed, the flight ends (crash or miss), or `HORIZON_S` runs out; after a pass it
rolls `EXIT_S` more, so a pass too fast to make the next turn is charged with the crash that follows. Its
cost is the paper's

    L = √(Δx² + Δy² + Δz² + (|Δψ| − π/2)²) · T_arrival  (+ CRASH_PENALTY on a crash or miss)

with Δ between the true target gate and the drone at the end of the rollout and T_arrival the rollout's
length (`app.features.cost`).
"""

from __future__ import annotations

import copy
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.features import cost
from app.frames import quat_to_rot, rot_to_euler, wrap_pi
from app.pipeline import FixedSelector, Pipeline, TickOutput, TickReason
from app.planners import SWITCHER_CLASSES, Strategy
from sim_bridge.lockstep import LockstepSim
from sim_bridge.lockstep_flight import TICK_HZ, step_tick

DECISION_TICKS = 10  # a decision every 10 ticks (0.67 s) while tracking
HORIZON_S = 2.0
EXIT_S = 0.6  # after the target gate, keep rolling this long: a crash there is charged to the decision


class RolloutOutcome(str, Enum):
    """How one strategy's rollout ended (over all its realizations)."""

    CRASH = "crash"  # any realization crashed or missed the gate
    ARRIVED = "arrived"  # every realization passed the target gate (and survived the exit)
    HORIZON = "horizon"  # otherwise: the horizon ran out before the gate
    SKIPPED = "skipped"  # not rolled out (a label run restricted to some classes); its figures are NaN

    @property
    def code(self) -> int:
        """The int8 that label files store: the position in this order (crash = 0)."""
        return _OUTCOME_ORDER.index(self)


_OUTCOME_ORDER = tuple(RolloutOutcome)


@dataclass(frozen=True)
class Branches:
    """The 5 switcher classes rolled forward from one snapshot (arrays in `SWITCHER_CLASSES` order, each the
    mean over the realizations): the paper's cost L (+ the crash penalty), how each ended, the rollout's
    length until the gate pass or the end, the share of realizations that crashed or missed, and the
    distance left to the target gate (0 once passed). The last three let a label recipe be re-costed offline
    (e.g. with a time-to-go term) without flying again."""

    costs: NDArray[np.float64]
    outcomes: list[RolloutOutcome]
    arrival_s: NDArray[np.float64]
    crash_frac: NDArray[np.float64]
    dist_m: NDArray[np.float64]


def run_ticks(sim: LockstepSim, pipe: Pipeline, out: TickOutput | None, n_ticks: int | None,
              stop_gate: int | None, limit_s: float,
              on_tick: Callable[[TickOutput], None] | None = None) -> tuple[TickOutput | None, float]:
    """Tick the pipeline (and stream its setpoints) for n ticks, or until gate `stop_gate` is passed."""
    t0 = sim.t_s
    k = 0
    while sim.vehicle.outcome is None and sim.t_s - t0 < limit_s and (n_ticks is None or k < n_ticks):
        if stop_gate is not None and sim.vehicle.gates_passed > stop_gate:
            break
        out = step_tick(sim, pipe, stop_gate)
        if on_tick is not None:
            on_tick(out)
        k += 1
    return out, sim.t_s - t0


def snapshot(sim: LockstepSim, pipe: Pipeline) -> tuple[LockstepSim, Pipeline, list[NDArray[np.float32]]]:
    """Deep copies of the simulator and the pipeline (sharing the read-only perception, renderer and noise
    schedule), and the perception's ring buffer to restore before flying the copy."""
    cam = sim.camera
    memo: dict[int, Any] = {id(pipe.perception): pipe.perception, id(sim.cfg): sim.cfg}
    if cam is not None:
        memo.update({id(cam.renderer): cam.renderer, id(cam.schedule): cam.schedule})
    sim_c, pipe_c = copy.deepcopy((sim, pipe), memo)
    return sim_c, pipe_c, pipe.perception.snapshot()


def rollout_costs(sim: LockstepSim, pipe: Pipeline, horizon_s: float, exit_s: float = EXIT_S,
                  realizations: int = 1, classes: tuple[Strategy, ...] | None = None) -> Branches:
    """Cost of each switcher class from this state (mean over `realizations` sensor-noise draws, the first
    being the flight's own); the state itself is left untouched. Every strategy sees the same draws, and each
    rollout starts from its own copy of the state, so a class's figures do not depend on which others are
    rolled: `classes` rolls only those (the rest are NaN and SKIPPED) and gives the same numbers for them."""
    gate_index = sim.vehicle.gates_passed
    gate = sim.cfg.track.gates[gate_index]
    buffer = pipe.perception.snapshot()
    n = len(SWITCHER_CLASSES)
    costs, arrival_s, crash_frac, dist_m = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    outcomes: list[RolloutOutcome] = []
    for k, strategy in enumerate(SWITCHER_CLASSES):
        if classes is not None and strategy not in classes:
            costs[k] = arrival_s[k] = crash_frac[k] = dist_m[k] = np.nan
            outcomes.append(RolloutOutcome.SKIPPED)
            continue
        total, crashes, arrivals, t_sum, d_sum = 0.0, 0, 0, 0.0, 0.0
        for r in range(realizations):
            s, p, _ = snapshot(sim, pipe)
            if r > 0 and s.camera is not None:
                s.camera.seed = int(s.camera.seed) * 64 + r  # another sensor-noise draw, same episodes
            p.perception.restore(buffer)
            p.selector = FixedSelector(strategy)
            out, elapsed = run_ticks(s, p, None, None, gate_index, horizon_s)
            st = s.vehicle.state
            yaw = rot_to_euler(quat_to_rot(st.quat_wxyz))[2]
            arrived = s.vehicle.gates_passed > gate_index
            dpos = np.zeros(3) if arrived else gate.pos - st.pos_ned_m
            if arrived and s.vehicle.outcome is None and exit_s > 0.0:
                # The exit counts too: a pass too fast to make the next turn ends in a crash just after the gate.
                run_ticks(s, p, out, int(round(exit_s * TICK_HZ)), None, exit_s)
            crashed = s.vehicle.outcome not in (None, "success")
            total += cost(dpos, float(wrap_pi(gate.yaw_rad - yaw)), max(elapsed, 1.0 / TICK_HZ), crashed)
            crashes += crashed
            arrivals += arrived
            t_sum += elapsed
            d_sum += float(np.linalg.norm(dpos))
        costs[k] = total / realizations
        arrival_s[k], crash_frac[k], dist_m[k] = t_sum / realizations, crashes / realizations, d_sum / realizations
        outcomes.append(RolloutOutcome.CRASH if crashes else RolloutOutcome.ARRIVED if arrivals == realizations
                        else RolloutOutcome.HORIZON)
    pipe.perception.restore(buffer)
    return Branches(costs, outcomes, arrival_s, crash_frac, dist_m)


def fly_oracle(sim: LockstepSim, pipe: Pipeline, time_limit_s: float, decision_ticks: int = DECISION_TICKS,
               horizon_s: float = HORIZON_S,
               on_tick: Callable[[TickOutput], None] | None = None) -> Counter[str]:
    """The hindsight oracle (benchmarks only): at every decision, branch all 5 strategies and fly the cheapest.
    `on_tick(out)` after each tick the flight itself flies (not the branches')."""
    shares: Counter[str] = Counter()
    t_end = sim.t_s + time_limit_s
    out: TickOutput | None = None
    sim.step(1.0 / TICK_HZ)

    def count(o: TickOutput) -> None:
        shares[o.strategy.value] += 1
        if on_tick is not None:
            on_tick(o)

    while sim.vehicle.outcome is None and not pipe.done and sim.t_s < t_end:
        if out is not None and out.reason is TickReason.TRACK and sim.vehicle.gates_passed < len(sim.cfg.track.gates):
            c = rollout_costs(sim, pipe, horizon_s).costs
            pipe.selector = FixedSelector(SWITCHER_CLASSES[int(np.argmin(c))])
        out, _ = run_ticks(sim, pipe, out, decision_ticks, None, time_limit_s, count)
    return shares
