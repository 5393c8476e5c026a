"""Simulator branching: snapshot the lock-step flight and roll every switcher class forward from the same state.

Used by the hindsight oracle (`uds sim --planner oracle`, benchmarks only) and by the switcher's label
generation (`models.training.planner_data`).

The flight is paused between two events and copied (`LockstepFlight.branch`): the vehicle, the camera's
schedule, the flight program's core (pipeline, mission, limits) and its task schedule, and CovNet's ring
buffer. Each copy resumes `Flight` in the air, so a rollout flies what the race flies (the 50 Hz stream, the
mission's rules, the setpoint limits, telemetry as PX4 reports it). From the paused state each of the 5
strategies is rolled forward with the same noise and the same perception until the referee
counts the target gate passed, the flight ends (crash or miss), or `HORIZON_S` runs out; after a pass it
rolls `EXIT_S` more, so a pass too fast to make the next turn is charged with the crash that follows. With
`gates_ahead` 2 a rollout flies on through the gate after the target too: how a class leaves one gate decides
how late the next is seen, and the crash that follows is charged to the decision that caused it. Its cost is
the paper's

    L = √(Δx² + Δy² + Δz² + (|Δψ| − π/2)²) · T_arrival  (+ CRASH_PENALTY on a crash or miss)

with Δ between the true gate the rollout was flying to when it ended and the drone, and T_arrival the
rollout's length (`app.core.features.cost`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from app.core.features import cost
from app.core.frames import quat_to_rot, rot_to_euler, wrap_pi
from app.core.pipeline import FixedSelector, TickReason
from app.core.planners import SWITCHER_CLASSES, Strategy
from sim_bridge.world.lockstep_loop import LockstepFlight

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


def _realization(flight: LockstepFlight, strategy: Strategy, draw: int, last_index: int, horizon_s: float,
                 exit_s: float) -> tuple[float, bool, bool, float, float]:
    """One strategy's rollout from the paused flight, through gate `last_index`: (cost, crashed, arrived,
    elapsed s, distance left m)."""
    gates = flight.sim.cfg.track.gates
    b = flight.branch(FixedSelector(strategy), noise_draw=draw)
    s = b.sim
    t0 = s.t_s
    try:
        b.run_until(lambda: s.vehicle.outcome is not None or s.vehicle.gates_passed > last_index
                    or s.t_s - t0 >= horizon_s - 1e-9)
        elapsed = s.t_s - t0
        st = s.vehicle.state
        gate = gates[min(s.vehicle.gates_passed, last_index)]  # the gate it was flying to when it stopped
        yaw = rot_to_euler(quat_to_rot(st.quat_wxyz))[2]
        arrived = s.vehicle.gates_passed > last_index
        dpos = np.zeros(3) if arrived else gate.pos - st.pos_ned_m
        if arrived and s.vehicle.outcome is None and exit_s > 0.0 and not b.done:
            # The exit counts too: a pass too fast to make the next turn ends in a crash just after the gate.
            t1 = s.t_s
            b.run_until(lambda: s.vehicle.outcome is not None or s.t_s - t1 >= exit_s - 1e-9)
    finally:
        b.close()
    crashed = s.vehicle.outcome not in (None, "success")
    min_s = 1.0 / flight.cfg.planner.tick_hz
    return (cost(dpos, float(wrap_pi(gate.yaw_rad - yaw)), max(elapsed, min_s), crashed), crashed, arrived,
            elapsed, float(np.linalg.norm(dpos)))


def rollout_costs(flight: LockstepFlight, horizon_s: float, exit_s: float = EXIT_S, realizations: int = 1,
                  classes: tuple[Strategy, ...] | None = None, gates_ahead: int = 1) -> Branches:
    """Cost of each switcher class from the paused flight's state (mean over `realizations` sensor-noise
    draws, the first being the flight's own); the flight itself is left untouched. Every strategy sees the
    same draws, and each rollout starts from its own copy of the state, so a class's figures do not depend on
    which others are rolled: `classes` rolls only those (the rest are NaN and SKIPPED) and gives the same
    numbers for them. A rollout ends after `gates_ahead` gate passes (fewer where the course ends sooner)."""
    if gates_ahead < 1:
        raise ValueError("gates_ahead must be ≥ 1")
    gate_index = flight.sim.vehicle.gates_passed
    n_gates = len(flight.sim.cfg.track.gates)
    if gate_index >= n_gates:
        raise ValueError("every gate is passed: no rollout to cost")
    last_index = min(gate_index + gates_ahead, n_gates) - 1
    perception = flight.core.pipeline.perception
    buffer = perception.snapshot()
    n = len(SWITCHER_CLASSES)
    costs, arrival_s, crash_frac, dist_m = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    outcomes: list[RolloutOutcome] = []
    for k, strategy in enumerate(SWITCHER_CLASSES):
        if classes is not None and strategy not in classes:
            costs[k] = arrival_s[k] = crash_frac[k] = dist_m[k] = np.nan
            outcomes.append(RolloutOutcome.SKIPPED)
            continue
        runs = []
        for r in range(realizations):
            perception.restore(buffer)
            runs.append(_realization(flight, strategy, r, last_index, horizon_s, exit_s))
        c, crashed, arrived, elapsed, dist = (np.array(col, float) for col in zip(*runs, strict=True))
        costs[k], crash_frac[k] = float(c.mean()), float(crashed.mean())
        arrival_s[k], dist_m[k] = float(elapsed.mean()), float(dist.mean())
        outcomes.append(RolloutOutcome.CRASH if crashed.any() else RolloutOutcome.ARRIVED if arrived.all()
                        else RolloutOutcome.HORIZON)
    perception.restore(buffer)
    return Branches(costs, outcomes, arrival_s, crash_frac, dist_m)


def oracle(horizon_s: float = HORIZON_S) -> Callable[[LockstepFlight], None]:
    """The hindsight oracle (benchmarks only), as a race's `on_window`: at every decision while the pipeline
    tracks a gate, branch all 5 strategies and fly the cheapest until the next decision."""

    def decide(flight: LockstepFlight) -> None:
        out = flight.core.last_output
        if out is not None and out.reason is TickReason.TRACK and \
                flight.sim.vehicle.gates_passed < len(flight.sim.cfg.track.gates):
            c = rollout_costs(flight, horizon_s).costs
            flight.core.pipeline.selector = FixedSelector(SWITCHER_CLASSES[int(np.argmin(c))])

    return decide
