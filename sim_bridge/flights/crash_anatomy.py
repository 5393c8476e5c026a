"""Why a simulated flight crashed: one cause per crash or miss, from the flight log and the simulator's truth.

The flight log's tick records (what the program saw and planned) are compared with the true gate positions
and the true vehicle position at each tick. Rules, in this order, over the `WINDOW_S` before the crash:

- `lost_gate`: at least half the ticks found no gate (the pipeline was searching);
- `exit_turn`: the referee counted a gate passed within the window: the crash came on the way out of it;
- `perception`: when the trajectory committed to the gate (the first `commit` tick for it, or the last tick
  if it never committed) the gate estimate was more than `ESTIMATE_TOL_M` from the true centre — more than
  the opening's half-width minus the drone's radius, 0.8 − 0.3 m, is a miss by construction, whatever flew;
- `switching`: the strategy that flew changed within the window (and the estimate was good);
- `tracking`: the vehicle was more than `TRACKING_TOL_M` from its setpoint;
- `other`.

The tolerances are the geometry's, not fitted to any benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

WINDOW_S = 1.0
ESTIMATE_TOL_M = 0.5
TRACKING_TOL_M = 0.5
CAUSES = ("lost_gate", "exit_turn", "perception", "switching", "tracking", "other")


@dataclass(frozen=True)
class CrashAnatomy:
    cause: str
    estimate_error_m: float | None  # at commit (or the last tick), for the gate flown to
    tracking_error_m: float | None  # worst |setpoint − position| in the window
    target_gate: int | None

    def to_json(self) -> dict[str, Any]:
        r = lambda v: None if v is None else round(float(v), 3)  # noqa: E731
        return {"cause": self.cause, "estimate_error_m": r(self.estimate_error_m),
                "tracking_error_m": r(self.tracking_error_m), "target_gate": self.target_gate}


def crash_anatomy(ticks: list[dict[str, Any]], truth_pos_ned_m: list[np.ndarray], gates_ned_m: list[np.ndarray],
                  gate_passed_t_s: list[float], crash_t_s: float) -> CrashAnatomy:
    """`ticks`: the log's tick records; `truth_pos_ned_m[k]`: the true position at tick k; `gates_ned_m`: the
    true gate centres; `gate_passed_t_s`: when the referee counted each pass; `crash_t_s`: the verdict's time."""
    recent = [k for k, r in enumerate(ticks) if crash_t_s - WINDOW_S <= r["t_s"] <= crash_t_s]
    target = int(ticks[recent[-1]]["target_gate"]) % len(gates_ned_m) if recent else None
    est_err: float | None = None
    if target is not None:
        mine = [r for r in ticks if int(r["target_gate"]) % len(gates_ned_m) == target and r["t_s"] <= crash_t_s]
        commit = next((r for r in mine if r["reason"] == "commit"), mine[-1] if mine else None)
        if commit is not None:
            est_err = float(np.linalg.norm(np.asarray(commit["gate_pos_ned_m"]) - gates_ned_m[target]))
    track_err = max((float(np.linalg.norm(np.asarray(ticks[k]["setpoint"]["pos"]) - truth_pos_ned_m[k]))
                     for k in recent), default=None)
    if recent and sum(ticks[k]["reason"] == "search" for k in recent) >= 0.5 * len(recent):
        cause = "lost_gate"
    elif any(crash_t_s - WINDOW_S <= t <= crash_t_s for t in gate_passed_t_s):
        cause = "exit_turn"
    elif est_err is not None and est_err > ESTIMATE_TOL_M:
        cause = "perception"
    elif len({ticks[k]["strategy"] for k in recent}) > 1:
        cause = "switching"
    elif track_err is not None and track_err > TRACKING_TOL_M:
        cause = "tracking"
    else:
        cause = "other"
    return CrashAnatomy(cause, est_err, track_err, target)
