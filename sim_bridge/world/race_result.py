"""One simulated race as every way of flying the simulator reports it (`uds sim`, the race benchmark)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class SimResult:
    """One simulated race, scored by the referee; `ended`/`exit_code` are the flight program's own view
    (None for the scripted demo pilot). `extra` carries the crash anatomy and the mean ground speed; `trace`,
    the per-tick record the benchmark's plots use, goes into the JSON only when asked for. The run's identity
    (planner, seed, noise, track, filter, transport) is filled in by whoever chose them."""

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
    trace: dict[str, Any] | None = None
    planner: str | None = None
    seed: int | None = None
    noise: str | None = None
    track: str | None = None
    use_filter: bool | None = None
    transport: str | None = None

    def to_json(self, with_trace: bool = False) -> dict[str, Any]:
        out = {"success": self.success, "lap_time_s": self.lap_time_s, "gates_passed": self.gates_passed,
               "gates_total": self.gates_total, "crash": self.crash, "planner_share": self.planner_share,
               "sim_time_s": round(self.sim_time_s, 4), "wall_time_s": round(self.wall_time_s, 4),
               "ended": self.ended, "exit_code": self.exit_code}
        out.update(self.extra)
        if with_trace and self.trace is not None:
            out["trace"] = self.trace
        identity = {"planner": self.planner, "seed": self.seed, "noise": self.noise, "track": self.track,
                    "filter": self.use_filter, "transport": self.transport}
        out.update({k: v for k, v in identity.items() if v is not None})
        return out
